//! Weight averaging of checkpoints of one training run (Izmailov et al., 2018, "Averaging
//! Weights Leads to Wider Optima"): late checkpoints of a leg scatter around a plateau
//! (closed-loop SR moved by ±1 point from one kept checkpoint to the next), and their mean
//! sits nearer its centre than any one of them.

use crate::params::Collect;
use burn::module::{Module, ModuleMapper, Param};
use burn::prelude::*;

#[derive(Debug, thiserror::Error)]
pub enum AverageError {
    #[error("nothing to average")]
    Empty,
    #[error("model {index} has {got} float parameters, model 0 has {want}: not the same architecture")]
    Count { index: usize, got: usize, want: usize },
    #[error("model {index}, parameter {param}: shape {got:?}, model 0 has {want:?}")]
    Shape { index: usize, param: usize, got: Vec<usize>, want: Vec<usize> },
}

/// Replaces the k-th float parameter by `values[k]` (same visiting order as [`crate::params::Collect`]).
struct Replace {
    values: Vec<Tensor<1>>,
    next: usize,
}

impl ModuleMapper for Replace {
    fn map_float<const D: usize>(&mut self, param: Param<Tensor<D>>) -> Param<Tensor<D>> {
        let k = self.next;
        self.next += 1;
        match self.values.get(k).cloned() {
            Some(v) => param.map(|t| v.reshape(t.dims())),
            None => param,
        }
    }
}

/// The element-wise mean of the float parameters of `models` (same architecture), in the
/// structure of the first. Integer and boolean parameters (none in the planner) are the
/// first model's.
pub fn average<M: Module>(models: Vec<M>) -> Result<M, AverageError> {
    let n = models.len();
    let mut it = models.into_iter();
    let first = it.next().ok_or(AverageError::Empty)?;
    let mut base = Collect(vec![]);
    first.visit(&mut base);
    let want = base.0.len();
    let mut sums: Vec<Tensor<1>> = base.0.iter().map(|(t, _)| t.clone()).collect();
    for (index, m) in it.enumerate().map(|(i, m)| (i + 1, m)) {
        let mut c = Collect(vec![]);
        m.visit(&mut c);
        if c.0.len() != want {
            return Err(AverageError::Count { index, got: c.0.len(), want });
        }
        for (param, ((t, dims), (_, want_dims))) in c.0.into_iter().zip(&base.0).enumerate() {
            if &dims != want_dims {
                return Err(AverageError::Shape { index, param, got: dims, want: want_dims.clone() });
            }
            sums[param] = sums[param].clone() + t;
        }
    }
    let values = sums.into_iter().map(|s| s.div_scalar(n as f64)).collect();
    Ok(first.map(&mut Replace { values, next: 0 }))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::PlannerConfig;
    use crate::planner::VntPa;

    fn floats(m: &VntPa) -> Vec<f32> {
        let mut c = Collect(vec![]);
        m.visit(&mut c);
        c.0.into_iter().flat_map(|(t, _)| t.into_data().convert::<f32>().try_to_vec::<f32>().unwrap_or_default()).collect()
    }

    #[test]
    fn the_average_is_the_elementwise_mean_and_mismatches_are_errors() {
        let dev = crate::cpu_device();
        let cfg = PlannerConfig { l_map: 1, l_read: 1, ..PlannerConfig::cpu() };
        let (a, b, c) = (VntPa::new(&cfg, &dev), VntPa::new(&cfg, &dev), VntPa::new(&cfg, &dev));
        let (fa, fb, fc) = (floats(&a), floats(&b), floats(&c));
        assert_ne!(fa, fb, "independent initialisations");
        let m = average(vec![a.clone(), b, c]).expect("same architecture");
        let fm = floats(&m);
        assert_eq!(fm.len(), fa.len());
        for k in 0..fm.len() {
            let want = (fa[k] + fb[k] + fc[k]) / 3.0;
            assert!((fm[k] - want).abs() <= 1e-6 * (1.0 + want.abs()), "parameter element {k}: {} vs {want}", fm[k]);
        }
        assert_eq!(floats(&average(vec![a.clone()]).expect("one")), fa, "the mean of one model is itself");
        let deeper = VntPa::new(&PlannerConfig { l_map: 2, l_read: 1, ..PlannerConfig::cpu() }, &dev);
        assert!(matches!(average(vec![a, deeper]), Err(AverageError::Count { index: 1, .. })));
        assert!(matches!(average(Vec::<VntPa>::new()), Err(AverageError::Empty)));
    }
}
