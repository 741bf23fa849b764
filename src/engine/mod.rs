//! The engine: sparse equality-constrained weighted least squares by SQP with Newton-KKT steps.
//!
//! Problem: minimise `sum_i (x_i - z_i)^2 / V_i` over the measured variables subject to
//! `c_k(x) = 0` for every constraint block `k`. Variables are measured (observation `z_i`,
//! variance `V_i > 0`), free (initial guess, no prior) or fixed (known value).
//!
//! Blocks are written once, generic over num-dual's `DualNum<Primitive = f64>`; the engine
//! seeds dual numbers on each block's own variables to get exact Jacobians (and, with
//! [`HessianMode::Exact`], second-order duals for the Lagrangian Hessian).

// Index-based loops read best in the sparse kernels (several arrays share one index).
#![allow(clippy::needless_range_loop)]

mod error;
mod eval;
mod kkt;
mod linalg;
mod observer;
mod problem;
mod settings;
mod solution;
mod solver;
mod stats;

pub use error::Error;
pub use eval::{JacobianCheck, check_jacobian};
pub use observer::{IterationInfo, ObserverAction};
pub use problem::{Block, BlockId, Problem, VarId, VarKind, Variable};
pub use settings::{HessianMode, KktStrategy, Settings};
pub use solution::{Solution, Statistics, Status, Timings};
pub use solver::{solve, solve_with_observer};
