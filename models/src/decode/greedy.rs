//! The planner's action decoder at run time (paper Sec. III-D, step 4): greedy, guarded,
//! and over ensemble groups.

use super::guard::{alternative_action, cut_at_later_stop, DecodeGuard};
use crate::config::{N_ACTIONS, START_TOKEN};
use crate::planner::VntPa;
use burn::prelude::*;
use burn::tensor::activation::log_softmax;

impl VntPa {
    /// Step 4 at run time: greedy decoding, each step conditioned on the chosen actions.
    /// Returns `[N, H]` action indices.
    pub fn decode_greedy(&self, z: Tensor<2>) -> Vec<Vec<usize>> {
        self.decode_guarded(z, DecodeGuard::default())
    }

    /// Greedy decoding under the two rules of `DecodeGuard`; with the default guard it is
    /// plain greedy decoding. The GRU is conditioned on the actions chosen, so a replaced
    /// action steers the rest of the chunk. With a `StopCheck` a chunk can come out shorter
    /// than H: it ends before a STOP that follows its first action.
    pub fn decode_guarded(&self, z: Tensor<2>, guard: DecodeGuard) -> Vec<Vec<usize>> {
        self.decode_ensemble(z, guard, 1)
    }

    /// [`VntPa::decode_guarded`] over groups of `copies` consecutive rows of `z` (see
    /// [`super::ensemble`]): each group decodes one chunk from the mean of its rows' action
    /// log-probabilities, and every row is conditioned on the actions chosen for its group.
    /// One copy is plain guarded decoding.
    pub fn decode_ensemble(&self, z: Tensor<2>, guard: DecodeGuard, copies: usize) -> Vec<Vec<usize>> {
        let copies = copies.max(1);
        let rows = z.dims()[0];
        let nz = rows / copies;
        let dev = z.device();
        let mut prev = Tensor::<2, Int>::full([rows, 1], START_TOKEN, &dev);
        let mut state = z;
        let mut out = vec![Vec::with_capacity(self.config.horizon); nz];
        for l in 0..self.config.horizon {
            let x = self.action_embed.forward(prev).squeeze_dim::<2>(1);
            state = self.gru.forward(x, state);
            let mut logits = self.head.forward(state.clone());
            if copies > 1 {
                logits = log_softmax(logits, 1).reshape([nz, copies, N_ACTIONS]).mean_dim(1).reshape([nz, N_ACTIONS]);
            }
            // Built only when a STOP is to be masked: plain greedy decoding stays as it was.
            if let Some(check) = guard.stop {
                let blocked: Vec<bool> = out.iter().map(|chosen| !check.allows_stop(chosen)).collect();
                if blocked.iter().any(|&b| b) {
                    let m: Vec<f32> = blocked.iter().flat_map(|&b| (0..N_ACTIONS).map(move |k| if b && k == 0 { -1e9 } else { 0.0 })).collect();
                    logits = logits + Tensor::<2>::from_data(TensorData::new(m, [nz, N_ACTIONS]), &dev);
                }
            }
            let a = match (l, guard.revisits) {
                (0, r) if r > 0 => {
                    let v: Vec<f32> = logits.into_data().convert::<f32>().try_to_vec::<f32>().unwrap_or_default();
                    let picks: Vec<i64> = v.chunks(N_ACTIONS).map(|row| alternative_action(row, r) as i64).collect();
                    Tensor::<2, Int>::from_data(TensorData::new(picks, [nz, 1]), &dev)
                }
                _ => logits.argmax(1), // [N, 1]
            };
            let vals: Vec<i64> = a.clone().into_data().convert::<i64>().try_to_vec::<i64>().unwrap_or_default();
            for (o, &v) in out.iter_mut().zip(&vals) {
                o.push(v as usize);
            }
            prev = match copies {
                1 => a,
                _ => Tensor::<2, Int>::from_data(
                    TensorData::new(vals.iter().flat_map(|&v| std::iter::repeat_n(v, copies)).collect::<Vec<i64>>(), [rows, 1]),
                    &dev,
                ),
            };
        }
        if guard.stop.is_some() {
            cut_at_later_stop(&mut out);
        }
        out
    }
}
