//! How a chunk of actions comes out of the network at run time, all under one
//! [`DecodeGuard`]:
//!
//! - [`guard`]: the loop guard and STOP check a deployed planner decodes under;
//! - [`greedy`]: greedy decoding, plain, guarded or over ensemble groups;
//! - [`ensemble`]: the test-time rotation ensemble;
//! - [`beam`]: beam search over the action chunk, and [`Decoding`], the choice among them.

pub mod beam;
pub mod ensemble;
mod greedy;
pub mod guard;

pub use beam::Decoding;
pub use guard::{DecodeGuard, LoopGuard, StopCheck};
