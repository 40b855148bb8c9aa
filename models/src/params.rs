//! Checks over a module's float parameters, whatever the module: the visitor that gathers
//! them (weight averaging uses it too) and the finiteness check the trainer runs after every
//! update.

use burn::module::{Module, ModuleVisitor, Param};
use burn::prelude::*;

/// Every float parameter, flattened, in visiting order, with its shape.
pub(crate) struct Collect(pub(crate) Vec<(Tensor<1>, Vec<usize>)>);

impl ModuleVisitor for Collect {
    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        // Untracked (`detach` would keep the parameter's require_grad and start a graph of its
        // own): on an autodiff device the reshape below would otherwise join the parameter's
        // graph. A parameter no backward reaches (the summarizer's under poses only) keeps its
        // graph, and the trainer's check after every update grew it by a node a step, which
        // Burn's sweep after each backward walks.
        let t = param.val().set_require_grad(false);
        let dims = t.dims().to_vec();
        self.0.push((t.reshape([dims.iter().product::<usize>()]), dims));
    }
}

/// How many float parameter elements of `m` are NaN or infinite. A finite loss does not make
/// a finite update (a gradient can overflow where the loss does not, and an overflowing
/// learning rate makes every update infinite), so the trainer checks the weights themselves
/// after each update, before a checkpoint could save them.
pub fn non_finite_elements<M: Module>(m: &M) -> usize {
    let mut c = Collect(vec![]);
    m.visit(&mut c);
    c.0.into_iter()
        .map(|(t, dims)| {
            let count = t.is_finite().bool_not().float().sum().into_data().convert::<f32>().try_to_vec::<f32>();
            // A count that cannot be read back counts the whole parameter as bad: this check
            // must never pass by failing.
            count.ok().and_then(|v| v.first().copied()).map_or(dims.iter().product(), |n| n as usize)
        })
        .sum()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::PlannerConfig;
    use crate::planner::VntPa;
    use burn::module::ModuleMapper;

    #[test]
    fn non_finite_weights_are_counted_element_by_element() {
        let dev = crate::cpu_device();
        let cfg = PlannerConfig { l_map: 1, l_read: 1, ..PlannerConfig::cpu() };
        let m = VntPa::new(&cfg, &dev);
        assert_eq!(non_finite_elements(&m), 0, "a fresh model is finite");
        let bad = m.map(&mut Poison { done: false });
        assert_eq!(non_finite_elements(&bad), 3, "one NaN, one +inf and one -inf in the first parameter");
    }

    /// The check runs after every training update on the autodiff device: what it reads must
    /// stay out of the graph, or every parameter that no backward reaches gains a node per step.
    #[test]
    fn collected_parameters_are_not_tracked_by_autodiff() {
        let dev = crate::cpu_device().autodiff();
        let cfg = PlannerConfig { l_map: 1, l_read: 1, poses_only: true, ..PlannerConfig::cpu() };
        let m = VntPa::new(&cfg, &dev);
        let mut c = Collect(vec![]);
        m.visit(&mut c);
        assert!(!c.0.is_empty());
        for (k, (t, _)) in c.0.iter().enumerate() {
            assert!(!t.is_tracked(), "parameter {k} is read into the autodiff graph");
        }
        assert_eq!(non_finite_elements(&m), 0);
    }

    /// Puts a NaN, +inf and -inf into the first three elements of the first float parameter.
    struct Poison {
        done: bool,
    }

    impl ModuleMapper for Poison {
        fn map_float<const D: usize>(&mut self, param: Param<Tensor<D>>) -> Param<Tensor<D>> {
            if std::mem::replace(&mut self.done, true) {
                return param;
            }
            param.map(|t| {
                let (dims, device) = (t.dims(), t.device());
                let mut v = t.into_data().convert::<f32>().try_to_vec::<f32>().unwrap();
                assert!(v.len() >= 3);
                v[0] = f32::NAN;
                v[1] = f32::INFINITY;
                v[2] = f32::NEG_INFINITY;
                Tensor::from_data(TensorData::new(v, dims), &device)
            })
        }
    }
}
