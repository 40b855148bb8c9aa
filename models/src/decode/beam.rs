//! Beam search over the action chunk.
//!
//! Greedy decoding picks each action of the chunk given the ones before it, so it finds the
//! most likely chunk only when every step's best action also starts the best continuation.
//! The decoder models the joint probability of the H actions (Eq. 6 trains it teacher-forced
//! on whole expert chunks), and a beam of `width` partial chunks, ranked by the sum of their
//! actions' log-probabilities, approximates its mode better. The beam spans the h actions the
//! robot executes before the next query; the rest of the chunk, which is never executed, is
//! decoded greedily after the best of them. Width 1 is greedy decoding.
//!
//! Measured on the 1,000 validation episodes with the shipped weights and the guard (session
//! 22): greedy 91.8 / 84.6 SR / SPL, a beam of 4 over the executed actions 89.0 / 82.5, and a
//! beam of 4 over the whole chunk of 8 88.0 / 81.6, losing successes as time-outs. The more
//! likely chunks are worse plans, so the planner decodes greedily by default
//! ([`DEFAULT_WIDTH`]); the beam stays for ablations (models/README.md).
//!
//! The decoding guard applies to every hypothesis: a STOP is masked (and the remaining
//! actions renormalised) where the hypothesis' dead-reckoned pose is outside the success
//! radius, a revisited query pose forces the first action, and the chosen chunk is cut at a
//! later STOP, exactly as in [`VntPa::decode_guarded`].

use super::guard::{alternative_action, cut_at_later_stop, DecodeGuard};
use crate::config::{N_ACTIONS, START_TOKEN};
use crate::planner::VntPa;
use burn::prelude::*;
use serde::{Deserialize, Serialize};

/// One partial chunk of a beam.
#[derive(Clone, Debug)]
struct Hypothesis {
    actions: Vec<usize>,
    log_prob: f32,
    /// Its row in the decoder's state tensor.
    row: usize,
}

/// Log-probabilities of the next action, `N_ACTIONS` per row, with STOP removed (and the
/// other actions renormalised) where `blocked`.
fn next_log_probs(row_logits: &[f32], blocked: bool) -> [f32; N_ACTIONS] {
    let first = if blocked { 1 } else { 0 };
    let max = row_logits[first..].iter().copied().fold(f32::NEG_INFINITY, f32::max);
    let log_z = max + row_logits[first..].iter().map(|&l| (l - max).exp()).sum::<f32>().ln();
    let mut out = [f32::NEG_INFINITY; N_ACTIONS];
    for k in first..N_ACTIONS {
        out[k] = row_logits[k] - log_z;
    }
    out
}

impl VntPa {
    /// Beam-search decoding of one chunk per row of `z` (`[N, d]`) under `guard`, keeping
    /// `width` hypotheses over the first `config.execute` actions; returns, for each row, the
    /// most likely such prefix followed by its greedy continuation to H actions, cut at a
    /// later STOP when the guard checks STOPs. Width 1 gives [`VntPa::decode_guarded`]'s chunks.
    pub fn decode_beam(&self, z: Tensor<2>, guard: DecodeGuard, width: usize) -> Vec<Vec<usize>> {
        let width = width.max(1);
        let nz = z.dims()[0];
        let dev = z.device();
        let mut beams: Vec<Vec<Hypothesis>> = (0..nz).map(|n| vec![Hypothesis { actions: vec![], log_prob: 0.0, row: n }]).collect();
        let mut state = z;
        let mut prev = Tensor::<2, Int>::full([nz, 1], START_TOKEN, &dev);
        for l in 0..self.config.horizon {
            let x = self.action_embed.forward(prev).squeeze_dim::<2>(1);
            state = self.gru.forward(x, state);
            // Four logits a row: the log-softmax, with STOP masking, is cheaper on the host.
            let logits: Vec<f32> = self.head.forward(state.clone()).into_data().convert::<f32>().try_to_vec::<f32>().unwrap_or_default();
            let mut next_rows: Vec<i64> = vec![];
            let mut next_actions: Vec<i64> = vec![];
            for beam in beams.iter_mut() {
                if l == self.config.execute {
                    // The executed prefix is chosen on its own log-probability (the beam is
                    // sorted best first), before any unexecuted action can weigh in.
                    beam.truncate(1);
                }
                let mut candidates: Vec<(f32, usize, usize)> = Vec::with_capacity(beam.len() * N_ACTIONS);
                for (h, hyp) in beam.iter().enumerate() {
                    let row = &logits[hyp.row * N_ACTIONS..(hyp.row + 1) * N_ACTIONS];
                    if l == 0 && guard.revisits > 0 {
                        // A revisited pose: the first action is forced, as in greedy decoding.
                        candidates.push((hyp.log_prob, h, alternative_action(row, guard.revisits)));
                        continue;
                    }
                    let blocked = guard.stop.is_some_and(|c| !c.allows_stop(&hyp.actions));
                    for (k, lp) in next_log_probs(row, blocked).into_iter().enumerate() {
                        if lp.is_finite() {
                            candidates.push((hyp.log_prob + lp, h, k));
                        }
                    }
                }
                // Ties go to the earlier hypothesis and the lower action index, as argmax does.
                candidates.sort_by(|a, b| b.0.total_cmp(&a.0).then(a.1.cmp(&b.1)).then(a.2.cmp(&b.2)));
                // Past the executed prefix the one hypothesis left goes on greedily.
                candidates.truncate(if l < self.config.execute { width } else { 1 });
                *beam = candidates
                    .into_iter()
                    .map(|(log_prob, h, k)| {
                        let parent = &beam[h];
                        next_rows.push(parent.row as i64);
                        next_actions.push(k as i64);
                        let mut actions = parent.actions.clone();
                        actions.push(k);
                        Hypothesis { actions, log_prob, row: next_rows.len() - 1 }
                    })
                    .collect();
            }
            let rows = next_rows.len();
            state = state.select(0, Tensor::<1, Int>::from_data(TensorData::new(next_rows, [rows]), &dev));
            prev = Tensor::<2, Int>::from_data(TensorData::new(next_actions, [rows, 1]), &dev);
        }
        let mut out: Vec<Vec<usize>> = beams.into_iter().map(|beam| beam.into_iter().next().map(|h| h.actions).unwrap_or_default()).collect();
        if guard.stop.is_some() {
            cut_at_later_stop(&mut out);
        }
        out
    }

    /// The chunks the planner executes under `decoding`: greedy, from the mean of an
    /// ensemble's rotated copies of each row ([`VntPa::decode_ensemble`]), or by a beam.
    /// `z` holds `decoding.copies()` rows per query, as [`VntPa::read_ensemble`] gives them.
    pub fn decode_chunks(&self, z: Tensor<2>, guard: DecodeGuard, decoding: Decoding) -> Vec<Vec<usize>> {
        match decoding {
            Decoding::Beam { width } => self.decode_beam(z, guard, width),
            Decoding::Ensemble { copies } => self.decode_ensemble(z, guard, copies),
        }
    }
}

/// The beam width the planner node and `vnt eval` use unless told otherwise: greedy decoding.
pub const DEFAULT_WIDTH: usize = 1;

/// How the planner turns its read-outs into chunks. A rotation ensemble and a beam are
/// alternatives (a beam over the ensemble's mean is not implemented), so one value names
/// exactly one of them and a combination the decoder cannot run cannot be built.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(try_from = "DecodingFlags", into = "DecodingFlags")]
pub enum Decoding {
    /// Greedy decoding of the mean of `copies` rotated frames (`models::ensemble`); one copy
    /// is the network as trained.
    Ensemble { copies: usize },
    /// A beam of `width` hypotheses over the executed actions, in one frame.
    Beam { width: usize },
}

impl Default for Decoding {
    fn default() -> Self {
        Self::Ensemble { copies: super::ensemble::DEFAULT_COPIES }
    }
}

#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum DecodingError {
    #[error("--rotations must be at least 1, got 0")]
    NoRotations,
    #[error("--beam must be at least 1, got 0")]
    NoBeam,
    #[error("--beam {beam} with --rotations {rotations}: a beam over the rotation ensemble is not implemented; use one of them")]
    BeamOverEnsemble { rotations: usize, beam: usize },
}

impl Decoding {
    /// The decoding that the command-line flags `--rotations` and `--beam` ask for.
    pub fn new(rotations: usize, beam: usize) -> Result<Self, DecodingError> {
        match (rotations, beam) {
            (0, _) => Err(DecodingError::NoRotations),
            (_, 0) => Err(DecodingError::NoBeam),
            (r, b) if r > 1 && b > 1 => Err(DecodingError::BeamOverEnsemble { rotations: r, beam: b }),
            (r, 1) => Ok(Self::Ensemble { copies: r }),
            (_, b) => Ok(Self::Beam { width: b }),
        }
    }

    /// The rotated frames the goal-aware context and the read-out are computed in.
    pub fn copies(self) -> usize {
        match self {
            Self::Ensemble { copies } => copies,
            Self::Beam { .. } => 1,
        }
    }

    /// The beam width; 1 for greedy decoding and ensembles.
    pub fn width(self) -> usize {
        match self {
            Self::Ensemble { .. } => 1,
            Self::Beam { width } => width,
        }
    }
}

/// The record of a [`Decoding`] in evaluation files: the two flags it was made from, so
/// files written before the type existed read the same.
#[derive(Serialize, Deserialize)]
struct DecodingFlags {
    #[serde(default = "one")]
    rotations: usize,
    #[serde(default = "one")]
    beam: usize,
}

fn one() -> usize {
    1
}

impl TryFrom<DecodingFlags> for Decoding {
    type Error = DecodingError;
    fn try_from(f: DecodingFlags) -> Result<Self, DecodingError> {
        Self::new(f.rotations, f.beam)
    }
}

impl From<Decoding> for DecodingFlags {
    fn from(d: Decoding) -> Self {
        Self { rotations: d.copies(), beam: d.width() }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::PlannerConfig;
    use crate::decode::StopCheck;
    use burn::tensor::activation::log_softmax;

    fn model() -> (VntPa, Tensor<2>) {
        let dev = crate::cpu_device();
        let cfg = PlannerConfig { l_map: 1, l_read: 1, ..PlannerConfig::cpu() };
        let m = VntPa::new(&cfg, &dev);
        let z = Tensor::<2>::random([24, cfg.d_model], burn::tensor::Distribution::Normal(0.0, 3.0), &dev);
        (m, z)
    }

    /// The log-probability of the first `n` actions of `chunk` under the decoder, teacher-forced.
    fn prefix_log_prob(m: &VntPa, z: Tensor<2>, chunk: &[usize], n: usize) -> f32 {
        let dev = z.device();
        let a = Tensor::<2, Int>::from_data(TensorData::new(chunk.iter().map(|&a| a as i64).collect::<Vec<_>>(), [1, chunk.len()]), &dev);
        let lp = log_softmax(m.decode_teacher(z, a), 2).into_data().try_to_vec::<f32>().unwrap();
        chunk.iter().take(n).enumerate().map(|(l, &k)| lp[l * N_ACTIONS + k]).sum()
    }

    #[test]
    fn the_flags_name_one_decoding_and_reject_what_cannot_run() {
        assert_eq!(Decoding::new(1, 1), Ok(Decoding::default()));
        assert_eq!(Decoding::new(3, 1), Ok(Decoding::Ensemble { copies: 3 }));
        assert_eq!(Decoding::new(1, 4), Ok(Decoding::Beam { width: 4 }));
        assert_eq!(Decoding::new(0, 1), Err(DecodingError::NoRotations));
        assert_eq!(Decoding::new(1, 0), Err(DecodingError::NoBeam));
        let both = Decoding::new(2, 4).unwrap_err();
        assert_eq!(both, DecodingError::BeamOverEnsemble { rotations: 2, beam: 4 });
        assert!(both.to_string().contains("--beam 4 with --rotations 2"), "{both}");
        assert_eq!((Decoding::Beam { width: 4 }.copies(), Decoding::Ensemble { copies: 3 }.width()), (1, 1));
    }

    #[test]
    fn a_decoding_is_recorded_as_its_flags_and_old_records_read_as_greedy() {
        #[derive(Serialize, Deserialize, PartialEq, Debug)]
        struct Options {
            guard: bool,
            #[serde(flatten)]
            decoding: Decoding,
        }
        let o = Options { guard: true, decoding: Decoding::Beam { width: 4 } };
        let json = serde_json::to_string(&o).unwrap();
        assert_eq!(json, r#"{"guard":true,"rotations":1,"beam":4}"#);
        assert_eq!(serde_json::from_str::<Options>(&json).unwrap(), o);
        let old: Options = serde_json::from_str(r#"{"guard":false}"#).unwrap();
        assert_eq!(old.decoding, Decoding::default());
        let bad = serde_json::from_str::<Options>(r#"{"guard":true,"rotations":2,"beam":3}"#).unwrap_err();
        assert!(bad.to_string().contains("--beam 3 with --rotations 2"), "{bad}");
    }

    #[test]
    fn width_one_is_greedy_decoding_with_and_without_the_guard() {
        let (m, z) = model();
        assert_eq!(m.decode_beam(z.clone(), DecodeGuard::default(), 1), m.decode_greedy(z.clone()));
        let check = StopCheck { robot: [0.0, 0.0, 0.0], goal: [0.5, 0.0], success_radius_m: 0.2, forward_step_m: 0.25, turn_rad: std::f64::consts::FRAC_PI_6 };
        for revisits in [0, 1, 2] {
            let g = DecodeGuard { revisits, stop: Some(check) };
            assert_eq!(m.decode_beam(z.clone(), g, 1), m.decode_guarded(z.clone(), g), "revisits {revisits}");
        }
    }

    #[test]
    fn the_executed_actions_are_at_least_as_likely_as_greedy_ones_and_the_rest_is_greedy() {
        let (m, z) = model();
        let (h, e) = (m.config.horizon, m.config.execute);
        let greedy = m.decode_beam(z.clone(), DecodeGuard::default(), 1);
        // 4^(e-1) = 64 hypotheses keep every prefix of the e = 4 executed actions: the beam is exact there.
        let wide = m.decode_beam(z.clone(), DecodeGuard::default(), 64);
        let mut better = 0;
        for n in 0..z.dims()[0] {
            let zn = z.clone().narrow(0, n, 1);
            assert_eq!(wide[n].len(), h);
            let (g, w) = (prefix_log_prob(&m, zn.clone(), &greedy[n], e), prefix_log_prob(&m, zn.clone(), &wide[n], e));
            assert!(w >= g - 1e-4, "row {n}: beam {w} below greedy {g}");
            better += (w > g + 1e-4) as usize;
            // After the executed prefix the chunk goes on greedily.
            let logits =
                m.decode_teacher(zn, Tensor::<2, Int>::from_data(TensorData::new(wide[n].iter().map(|&a| a as i64).collect::<Vec<_>>(), [1, h]), &z.device()));
            let best: Vec<usize> = logits.argmax(2).into_data().convert::<i64>().try_to_vec::<i64>().unwrap().into_iter().map(|a| a as usize).collect();
            assert_eq!(&wide[n][e..], &best[e..], "row {n}: the continuation is not greedy");
        }
        eprintln!("exact beam vs greedy on 24 rows: {better} executed prefixes more likely");
    }

    #[test]
    fn an_exhaustive_beam_finds_the_most_likely_executed_actions() {
        let dev = crate::cpu_device();
        let cfg = PlannerConfig { l_map: 1, l_read: 1, horizon: 3, execute: 3, ..PlannerConfig::cpu() };
        let m = VntPa::new(&cfg, &dev);
        let z = Tensor::<2>::random([4, cfg.d_model], burn::tensor::Distribution::Normal(0.0, 3.0), &dev);
        // 4^3 = 64 chunks; a beam of 16 keeps every prefix of length 2.
        let best = m.decode_beam(z.clone(), DecodeGuard::default(), 16);
        for (n, chunk) in best.iter().enumerate() {
            let zn = z.clone().narrow(0, n, 1);
            let mode = (0..64usize).map(|i| vec![i / 16, (i / 4) % 4, i % 4]).map(|c| prefix_log_prob(&m, zn.clone(), &c, 3)).fold(f32::NEG_INFINITY, f32::max);
            let got = prefix_log_prob(&m, zn, chunk, 3);
            assert!((got - mode).abs() < 1e-4, "row {n}: {got} vs the mode {mode}");
        }
    }

    #[test]
    fn masked_stops_stay_masked_in_every_hypothesis() {
        let (m, z) = model();
        // The goal is 10 m away: no chunk of 8 actions can reach it, so no STOP anywhere.
        let check = StopCheck { robot: [0.0, 0.0, 0.0], goal: [10.0, 0.0], success_radius_m: 0.2, forward_step_m: 0.25, turn_rad: std::f64::consts::FRAC_PI_6 };
        let chunks = m.decode_beam(z, DecodeGuard { revisits: 0, stop: Some(check) }, 6);
        for c in &chunks {
            assert_eq!(c.len(), m.config.horizon);
            assert!(!c.contains(&0), "{c:?}");
        }
    }
}
