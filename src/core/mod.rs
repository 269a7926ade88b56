//! The mathematics of rPB, knowing nothing of TOML, files or the command line.
//!
//! Bottom up: [`linalg`], [`fastmath`] and [`rng`] (numerical plumbing; `names`, the
//! did-you-mean of a misspelt name); [`ren`] and [`mlp`]
//! (the two learnable operators M1 and M2); [`plant`] (the system with its base controller,
//! behind the [`plant::Plant`] trait); [`controller`] (the operator M of rPB/bPB); [`loss`]
//! (the training cost and the collision count); [`lurie`] (certified incremental-gain bounds
//! of Lur'e systems by an SDP verified in f64); [`rollout`] (the closed loop under IMC and its
//! exact gradient by backpropagation through time; [`parallel`], how a batch's blocks share
//! the threads); [`optim`] (Adam and the learning-rate
//! schedule); [`gain`] (empirical lower estimates of incremental gains).
//!
//! Every differentiable piece has a forward step that records what its backward needs and a
//! vector–Jacobian product that *adds* into gradient buffers; each is checked against central
//! differences in its own tests.

pub mod controller;
pub(crate) mod fastmath;
pub mod gain;
pub mod lanes;
pub mod linalg;
pub mod loss;
#[cfg(feature = "certify")]
pub mod lurie;
pub mod mlp;
pub(crate) mod names;
pub mod optim;
pub mod parallel;
pub mod plant;
pub mod ren;
pub mod rng;
pub mod rollout;
