//! Problem definition: variables (measured, free, fixed) and constraint blocks.

use compact_str::CompactString;
use num_dual::DualNum;
use std::sync::Arc;

use super::Error;

/// Index of a variable in a [`Problem`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct VarId(pub usize);

/// Index of a constraint block in a [`Problem`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct BlockId(pub usize);

/// The three kinds of variable.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum VarKind {
    /// A measured quantity: observation `obs` with variance `var` (> 0); it is corrected.
    Measured {
        /// Observed value z.
        obs: f64,
        /// Variance V of the observation.
        var: f64,
    },
    /// An unknown with no prior; `init` is the starting value of the iterations.
    Free {
        /// Initial guess.
        init: f64,
    },
    /// A known value; it is not adjusted.
    Fixed {
        /// The known value.
        value: f64,
    },
}

/// A named variable.
#[derive(Debug, Clone, PartialEq)]
pub struct Variable {
    /// Human-readable name used in errors and reports (e.g. `alpha[3]`).
    pub name: CompactString,
    /// Kind and data.
    pub kind: VarKind,
}

/// A constraint block: residuals `c(x_S) = 0` over a small set `S` of variables.
///
/// Write [`Block::eval`] once, generic over the scalar: the engine calls it with dual numbers
/// to get exact derivatives. `x` holds the block's variables in the order given to
/// [`Problem::add_block`]; `out` has [`Block::residuals`] entries, all to be written.
///
/// ```
/// use num_dual::DualNum;
/// use olivar::engine::Block;
/// /// x0 + x1 + x2 = pi (the three angles of a triangle).
/// struct AngleSum;
/// impl Block for AngleSum {
///     fn residuals(&self) -> usize { 1 }
///     fn eval<D: DualNum<Primitive = f64> + Copy>(&self, x: &[D], out: &mut [D]) {
///         out[0] = x[0] + x[1] + x[2] - std::f64::consts::PI;
///     }
/// }
/// ```
pub trait Block: Send + Sync + 'static {
    /// Number of residuals this block returns.
    fn residuals(&self) -> usize;
    /// Evaluate the residuals at `x` into `out`.
    fn eval<D: DualNum<Primitive = f64> + Copy>(&self, x: &[D], out: &mut [D]);
}

/// Object-safe evaluation of a block with f64 and the dual types the engine needs.
pub(crate) trait ErasedBlock: Send + Sync {
    fn residuals(&self) -> usize;
    fn eval_f64(&self, x: &[f64], out: &mut [f64]);
    /// Residuals and row-major Jacobian (`residuals x x.len()`).
    fn jacobian(&self, x: &[f64], res: &mut [f64], jac: &mut [f64]);
    /// Full row-major Hessian of `lambda^T c` (`x.len() x x.len()`).
    fn lagrangian_hessian(&self, x: &[f64], lambda: &[f64], hess: &mut [f64]);
}

impl<B: Block> ErasedBlock for B {
    fn residuals(&self) -> usize {
        Block::residuals(self)
    }
    fn eval_f64(&self, x: &[f64], out: &mut [f64]) {
        self.eval(x, out)
    }
    fn jacobian(&self, x: &[f64], res: &mut [f64], jac: &mut [f64]) {
        super::eval::jacobian(self, x, res, jac)
    }
    fn lagrangian_hessian(&self, x: &[f64], lambda: &[f64], hess: &mut [f64]) {
        super::eval::lagrangian_hessian(self, x, lambda, hess)
    }
}

/// A constraint block placed in a problem.
#[derive(Clone)]
pub(crate) struct PlacedBlock {
    pub(crate) name: CompactString,
    /// Its variables: a range of [`Problem`]'s flat list (see [`Problem::vars_of`]).
    pub(crate) vars: std::ops::Range<usize>,
    pub(crate) block: Arc<dyn ErasedBlock>,
}

/// An equality-constrained weighted least-squares problem.
#[derive(Clone, Default)]
pub struct Problem {
    pub(crate) vars: Vec<Variable>,
    pub(crate) blocks: Vec<PlacedBlock>,
    /// The variables of every block, one after the other.
    pub(crate) block_vars: Vec<VarId>,
    /// The caller's elimination order (see [`Problem::set_elimination_order`]).
    pub(crate) elimination_order: Option<Vec<VarId>>,
    /// Inequality blocks `g(x_S) <= 0` (see [`Problem::add_inequality`]).
    pub(crate) inequalities: Vec<PlacedBlock>,
    /// Simple bounds on variables (see [`Problem::set_bounds`]).
    pub(crate) bounds: Vec<Bound>,
}

/// Index of an inequality block in a [`Problem`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct InequalityId(pub usize);

/// Bounds `lower <= x <= upper` on one variable (either side may be infinite).
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Bound {
    pub(crate) var: VarId,
    pub(crate) lower: f64,
    pub(crate) upper: f64,
}

impl Problem {
    /// An empty problem.
    pub fn new() -> Self {
        Self::default()
    }

    /// Add a measured variable (observation `obs`, variance `var`). Values are validated by
    /// the solver, which names the variable in its error.
    pub fn measured(&mut self, name: impl Into<CompactString>, obs: f64, var: f64) -> VarId {
        self.push(name.into(), VarKind::Measured { obs, var })
    }

    /// Add a free (unmeasured) variable with an initial guess.
    pub fn free(&mut self, name: impl Into<CompactString>, init: f64) -> VarId {
        self.push(name.into(), VarKind::Free { init })
    }

    /// Add a fixed (known) variable.
    pub fn fixed(&mut self, name: impl Into<CompactString>, value: f64) -> VarId {
        self.push(name.into(), VarKind::Fixed { value })
    }

    fn push(&mut self, name: CompactString, kind: VarKind) -> VarId {
        self.vars.push(Variable { name, kind });
        VarId(self.vars.len() - 1)
    }

    /// Reserve room for `vars` more variables and `blocks` more blocks reading `block_vars`
    /// variables in all, so that building a large problem does not regrow (and copy) its
    /// lists: the million-tree grove's build faulted in 4.6 GB for 2.6 GB kept.
    pub fn reserve(&mut self, vars: usize, blocks: usize, block_vars: usize) {
        self.vars.reserve(vars);
        self.blocks.reserve(blocks);
        self.block_vars.reserve(block_vars);
    }

    /// Add a constraint block reading `vars` (in that order).
    ///
    /// Errors if a variable id is unknown, repeated, or the block is empty.
    pub fn add_block<B: Block>(
        &mut self,
        name: impl Into<CompactString>,
        vars: &[VarId],
        block: B,
    ) -> Result<BlockId, Error> {
        self.place(name.into(), vars, Arc::new(block))
    }

    /// Add an inequality block `g(x_S) <= 0` reading `vars` (every residual row of the block
    /// is one inequality; write `a >= b` as `b - a <= 0`). A problem with any inequality or
    /// bound is solved by SQP with convex QP subproblems (see `docs/inequalities.md`).
    ///
    /// Errors as [`Problem::add_block`].
    pub fn add_inequality<B: Block>(
        &mut self,
        name: impl Into<CompactString>,
        vars: &[VarId],
        block: B,
    ) -> Result<InequalityId, Error> {
        self.add_inequality_erased(name.into(), vars, Arc::new(block))
    }

    /// [`Problem::add_inequality`] for a block object shared by many placements.
    pub fn add_shared_inequality<B: Block>(
        &mut self,
        name: impl Into<CompactString>,
        vars: &[VarId],
        block: &Arc<B>,
    ) -> Result<InequalityId, Error> {
        let block: Arc<dyn ErasedBlock> = block.clone();
        self.add_inequality_erased(name.into(), vars, block)
    }

    fn add_inequality_erased(
        &mut self,
        name: CompactString,
        vars: &[VarId],
        block: Arc<dyn ErasedBlock>,
    ) -> Result<InequalityId, Error> {
        let id = self.place(name, vars, block)?;
        // `place` appends to the equality blocks: move it to the inequalities.
        let placed = self.blocks.swap_remove(id.0);
        self.inequalities.push(placed);
        Ok(InequalityId(self.inequalities.len() - 1))
    }

    /// Bound variable `var` to `lower <= x <= upper` (use `f64::INFINITY` /
    /// `f64::NEG_INFINITY` for a one-sided bound). Setting bounds again on the same variable
    /// replaces them.
    ///
    /// # Errors
    /// [`Error::InvalidBound`] for an unknown or fixed variable, a NaN bound, `lower > upper`,
    /// or `lower = +inf` / `upper = -inf`.
    pub fn set_bounds(&mut self, var: VarId, lower: f64, upper: f64) -> Result<(), Error> {
        let name = |p: &Self| {
            p.vars
                .get(var.0)
                .map_or_else(|| format!("#{}", var.0), |v| v.name.to_string())
        };
        let bad = |p: &Self, reason: &str| {
            Err(Error::InvalidBound {
                name: name(p),
                index: var.0,
                lower,
                upper,
                reason: reason.to_string(),
            })
        };
        let Some(v) = self.vars.get(var.0) else {
            return bad(self, "is not a variable of the problem");
        };
        if matches!(v.kind, VarKind::Fixed { .. }) {
            return bad(self, "is fixed: a fixed variable cannot be bounded");
        }
        if lower.is_nan() || upper.is_nan() {
            return bad(self, "a bound is NaN");
        }
        if lower > upper {
            return bad(self, "the lower bound exceeds the upper bound");
        }
        if lower == f64::INFINITY || upper == f64::NEG_INFINITY {
            return bad(self, "no value satisfies the bounds");
        }
        self.bounds.retain(|b| b.var != var);
        self.bounds.push(Bound { var, lower, upper });
        Ok(())
    }

    /// Whether the problem has inequality blocks or bounds (and is solved through QPs).
    pub fn has_inequalities(&self) -> bool {
        !(self.inequalities.is_empty() && self.bounds.is_empty())
    }

    /// Number of inequality blocks.
    pub fn num_inequalities(&self) -> usize {
        self.inequalities.len()
    }

    /// Name of an inequality block.
    pub fn inequality_name(&self, id: InequalityId) -> Option<&str> {
        self.inequalities.get(id.0).map(|b| b.name.as_str())
    }

    /// Bounds `(lower, upper)` of a variable, when set.
    pub fn bounds(&self, var: VarId) -> Option<(f64, f64)> {
        self.bounds
            .iter()
            .find(|b| b.var == var)
            .map(|b| (b.lower, b.upper))
    }

    /// [`Problem::add_block`] for a block object shared by many placements: one allocation
    /// for all of them (a million-tree grove places about 8 million blocks of nine kinds).
    pub fn add_shared_block<B: Block>(
        &mut self,
        name: impl Into<CompactString>,
        vars: &[VarId],
        block: &Arc<B>,
    ) -> Result<BlockId, Error> {
        let block: Arc<dyn ErasedBlock> = block.clone();
        self.place(name.into(), vars, block)
    }

    pub(crate) fn place(
        &mut self,
        name: CompactString,
        vars: &[VarId],
        block: Arc<dyn ErasedBlock>,
    ) -> Result<BlockId, Error> {
        if vars.is_empty() || block.residuals() == 0 {
            return Err(Error::EmptyBlock {
                block: name.to_string(),
            });
        }
        for (k, v) in vars.iter().enumerate() {
            if v.0 >= self.vars.len() {
                return Err(Error::UnknownVariable {
                    block: name.to_string(),
                    index: v.0,
                    count: self.vars.len(),
                });
            }
            if vars[..k].contains(v) {
                return Err(Error::RepeatedVariable {
                    block: name.to_string(),
                    name: self.vars[v.0].name.to_string(),
                });
            }
        }
        let start = self.block_vars.len();
        self.block_vars.extend_from_slice(vars);
        self.blocks.push(PlacedBlock {
            name,
            vars: start..self.block_vars.len(),
            block,
        });
        Ok(BlockId(self.blocks.len() - 1))
    }

    /// The variables a placed block reads.
    pub(crate) fn vars_of(&self, b: &PlacedBlock) -> &[VarId] {
        &self.block_vars[b.vars.clone()]
    }

    /// All variables, indexed by [`VarId`].
    pub fn variables(&self) -> &[Variable] {
        &self.vars
    }

    /// Suggest the order in which the normal matrix's factorisation eliminates the free
    /// variables, in place of the engine's own fill-reducing ordering (AMD, or METIS nested
    /// dissection from 20 000 free variables). For a problem that knows its geometry: a
    /// nested dissection of a grid by its grid lines is found in linear time, where METIS
    /// takes most of the symbolic analysis on the largest groves. Entries that are not free
    /// variables are skipped, and free variables the order leaves out are eliminated after
    /// it, in index order. Only the normal KKT form (see
    /// [`KktStrategy`](super::KktStrategy)) uses it; the other forms order themselves.
    ///
    /// # Errors
    /// [`Error::InvalidEliminationOrder`] for an entry that is not a variable of the problem
    /// or repeats an earlier one.
    pub fn set_elimination_order(&mut self, order: &[VarId]) -> Result<(), Error> {
        let mut seen = vec![false; self.vars.len()];
        for (position, v) in order.iter().enumerate() {
            let problem = match seen.get_mut(v.0) {
                None => "is not a variable of the problem",
                Some(true) => "repeats an earlier entry",
                Some(s) => {
                    *s = true;
                    continue;
                }
            };
            return Err(Error::InvalidEliminationOrder {
                position,
                index: v.0,
                problem,
            });
        }
        self.elimination_order = Some(order.to_vec());
        Ok(())
    }

    /// The elimination order set by [`Problem::set_elimination_order`] (by the caller, or by
    /// a model's instantiation for a grid family), if any.
    pub fn elimination_order(&self) -> Option<&[VarId]> {
        self.elimination_order.as_deref()
    }

    /// Drop the elimination order [`Problem::set_elimination_order`] set: the engine orders
    /// the normal matrix itself again (AMD, or METIS nested dissection).
    pub fn clear_elimination_order(&mut self) {
        self.elimination_order = None;
    }

    /// Number of variables.
    pub fn num_vars(&self) -> usize {
        self.vars.len()
    }

    /// Number of constraint blocks.
    pub fn num_blocks(&self) -> usize {
        self.blocks.len()
    }

    /// Total number of scalar constraint rows.
    pub fn num_constraints(&self) -> usize {
        self.blocks.iter().map(|b| b.block.residuals()).sum()
    }

    /// Name of a block.
    pub fn block_name(&self, id: BlockId) -> Option<&str> {
        self.blocks.get(id.0).map(|b| b.name.as_str())
    }

    /// Variables read by a block.
    pub fn block_vars(&self, id: BlockId) -> Option<&[VarId]> {
        self.blocks.get(id.0).map(|b| self.vars_of(b))
    }

    /// Evaluate a block's residuals at the given full variable vector (f64).
    pub fn eval_block(&self, id: BlockId, values: &[f64]) -> Option<Vec<f64>> {
        let b = self.blocks.get(id.0)?;
        let x: Vec<f64> = self
            .vars_of(b)
            .iter()
            .map(|v| values.get(v.0).copied())
            .collect::<Option<_>>()?;
        let mut out = vec![0.0; b.block.residuals()];
        b.block.eval_f64(&x, &mut out);
        Some(out)
    }
}
