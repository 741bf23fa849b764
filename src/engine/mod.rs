//! The engine: sparse equality-constrained weighted least squares by SQP with Newton-KKT steps.
//!
//! Problem: minimise `sum_i (x_i - z_i)^2 / V_i` over the measured variables subject to
//! `c_k(x) = 0` for every constraint block `k`. Variables are measured (observation `z_i`,
//! variance `V_i > 0`), free (initial guess, no prior) or fixed (known value).
//!
//! Blocks are written once, generic over num-dual's `DualNum<Primitive = f64>`; the engine
//! seeds dual numbers on each block's own variables to get exact Jacobians (`DualSVec64<N>`
//! for arities up to 8, chunks of 16 seeded variables beyond) and, with
//! [`HessianMode::Exact`], hyper-dual numbers for the Lagrangian Hessian.
//!
//! # Algorithm
//!
//! SQP iterations (see `solver.rs`): evaluate residuals and Jacobians (rayon-parallel over
//! block chunks), refill the KKT values through slots computed once, factor, step, l1 merit
//! line search with one second-order correction. Stop on `|c|_inf <= feasibility_tol` and a
//! scaled stationarity below `stationarity_tol`, both evaluated at `x_k` with the multiplier
//! estimate from the KKT solve at `x_k` (so the factorisation at the returned point is kept
//! for statistics and covariances).
//!
//! # KKT strategy ([`KktStrategy`])
//!
//! * **Reduced** (Gauss-Newton, chosen by `Auto` unless `J_m V J_m^T` would have more than 4x
//!   the entries of `J`): the measured block `W = diag(1/V)` is eliminated in closed form,
//!   `dx_m = -r - V J_m^T lambda`, leaving `[[0, J_f^T], [J_f, -J_m V J_m^T]]` in (free,
//!   multipliers): the classic condition adjustment (with unknowns), of size free + rows.
//! * **Full**: `[[H + rho J^T J, J^T], [J, 0]]` in (measured, free, multipliers), with the
//!   right-hand side augmented by `rho J^T b`: an *equivalent* system (same step and
//!   multipliers) whose (1,1) block is positive definite for any well-posed problem, so the
//!   sign-regularised LDL^T is stable in any elimination order. `H = W` (Gauss-Newton) or
//!   `W + sum lambda_k Hess c_k` (exact Hessian, which always uses this form).
//!
//! The reduced form's zero free block makes its LDL^T depend on the AMD order: when the
//! factorisation breaks down or needs the LU fallback, the solver switches to the full form
//! for the rest of the run (seen on the lifted horizontal corridor).
//!
//! Both are factored by `linalg/` (the only module that uses faer): symmetric Ruiz
//! equilibration, `SymbolicCholesky` with AMD once per problem, `factorize_numeric_ldlt` with
//! dynamic regularisation by expected sign (+1 variables, -1 multipliers), iterative
//! refinement against the unregularised matrix, sparse LU if refinement stalls.
//!
//! # Rank and statistics
//!
//! Dependent constraint rows are found after solving by a dense elimination on tiny problems
//! and otherwise by a sign-regularised LDL^T of the positive semi-definite Gram matrix
//! `J C J^T` (a pivot vanishes exactly when its row depends on earlier ones, whatever the
//! order). Statistics are in `stats.rs`.
//!
//! # Datum defects
//!
//! The KKT matrix is nonsingular iff `J` has full row rank and `J_f` full column rank; when
//! the free columns are dependent (no fixed point in a network, a free variable no residual
//! depends on, free variables read only as a sum) the solve ends
//! [`Status::Underdetermined`] naming a set of free variables whose fixing determines the
//! rest (see its documentation for what remains valid). The normal form's `S` is positive
//! semi-definite and singular exactly then, so the pivots its factorisation regularised name
//! them at no cost (its condition estimate holds them fixed); the other forms factor the Gram
//! matrix `J_f^T D J_f` of the free columns under `Settings::rank_check`, with the code of the
//! row check.

// Index-based loops read best in the sparse kernels (several arrays share one index).
#![allow(clippy::needless_range_loop)]

mod claim;
mod error;
mod eval;
mod export;
pub mod func;
mod kkt;
mod linalg;
mod normal;
mod observer;
mod problem;
mod qp;
mod secant;
mod settings;
mod solution;
mod solver;
mod stats;

pub use error::Error;
pub use eval::{JacobianCheck, check_jacobian};
pub use export::{KktForm, KktSystem, Unknown, UnknownKind, kkt_system, start_values};
pub(crate) use linalg::DenseLu;
pub use observer::{IterationInfo, ObserverAction};
pub use problem::{Block, BlockId, InequalityId, Problem, VarId, VarKind, Variable};
pub use qp::{InequalityKind, InequalityRow};
pub use settings::{HessianMode, KktStrategy, Settings};
pub use solution::{Solution, Statistics, Status, Timings};
pub use solver::{solve, solve_with_observer};
