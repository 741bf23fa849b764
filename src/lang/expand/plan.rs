//! Planned expansion: a model laid out without anything per family member or per constraint
//! instance. Every declared family is a contiguous range of scalar variables (member `k`,
//! component `c` of family `f` is variable `first_var + k * rows + c`); every constraint case
//! is compiled once, for its first index, into residual rows over its inputs, and each input
//! is the member `base + sum_d step[d] * (i[d] - lo[d])` of one family, an affine function of
//! the instance's index `i`. Whoever builds the problem stamps the instances out by that
//! arithmetic and makes names only when it shows them (see [`Plan::member_name`]).
//!
//! It applies where [`super::expand_stamped`] does (no lets, no inequalities, index variables
//! only in subscripts) and, further, when every subscript is affine in the case's indices
//! (`j + 1`, `2 * n - 1`, parameters), no family has bounds, every free family with an
//! initial-value expression has data, and the data have the model's lengths. The range of
//! every input is checked over the whole index box, every two reads of one member must be the
//! same affine map, and two inputs of one family must be different members in every instance
//! (a constant offset, or a difference of one sign over the box in some dimension). Anything else makes [`expand_plan`] return `None`;
//! the caller then expands the model by stamping or the general way, which diagnoses or
//! handles it.

use std::collections::HashMap;

use super::{Env, Ex, Formulation, Inputs, MAX_CALL_DEPTH, ProgConstraintFamily, Stamping};
use super::{dim_len, flatten_index};
use crate::lang::ast::{BinOp, Expr, ExprKind, IndexPat, Relation, Role};
use crate::lang::check::{CheckedModel, int_like};
use crate::lang::graph::Graph;

/// Largest number of instances a planned model may have (declared families and constraint
/// cases together). Planning allocates nothing per instance, so the cap is the one of the
/// problems built from it: a whole grove of `grove::MAX_TREES` (10^7) trees has about
/// 19 x 10^7 instances.
pub const MAX_PLAN_INSTANCES: i64 = 250_000_000;

/// A declared family in a [`Plan`].
#[derive(Debug, Clone, PartialEq)]
pub struct PlanFamily {
    /// Name.
    pub name: String,
    /// Role.
    pub role: Role,
    /// Scalars per member (2 for points).
    pub rows: usize,
    /// Per dimension: first and last index.
    pub dims: Vec<(i64, i64)>,
    /// Its first variable.
    pub first_var: usize,
    /// Members held fixed (a free family's `fixed` members, or all of a family the data
    /// hold), sorted, flat.
    pub held: Vec<usize>,
}

impl PlanFamily {
    /// Number of members.
    pub fn len(&self) -> usize {
        self.dims.iter().map(|&(lo, hi)| dim_len(lo, hi)).product()
    }

    /// Whether the family has no member.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// The variable of component `c` of member `k`.
    pub fn var(&self, k: usize, c: usize) -> usize {
        self.first_var + k * self.rows + c
    }

    /// Whether member `k` is held fixed.
    pub fn is_held(&self, k: usize) -> bool {
        self.held.binary_search(&k).is_ok()
    }

    /// Whether member `k` is an unknown of the problem (measured, or free and not held).
    pub fn is_unknown(&self, k: usize) -> bool {
        match self.role {
            Role::Measured => true,
            Role::Free => !self.is_held(k),
            Role::Fixed | Role::Data => false,
        }
    }

    /// The flat position of an index, if it is a member.
    pub fn member(&self, idx: &[i64]) -> Option<usize> {
        if idx.len() != self.dims.len() {
            return None;
        }
        flatten_index(&self.dims, idx)
    }

    /// The index of member `k` (empty for an unindexed family).
    pub fn index(&self, k: usize) -> Vec<i64> {
        super::unflatten(&self.dims, k)
    }
}

/// One input of a [`PlanCase`]: component `comp` of member
/// `base + sum_d step[d] * (i[d] - lo[d])` of family `family`, for the instance of index `i`.
#[derive(Debug, Clone, PartialEq)]
pub struct PlanInput {
    /// Index into [`Plan::families`].
    pub family: usize,
    /// Component (0, or 1 for a point's y).
    pub comp: usize,
    /// The member the first instance reads.
    pub base: i64,
    /// Per case dimension: the member's change per unit step of that index.
    pub step: Vec<i64>,
}

/// A constraint case compiled once (see the module docs).
#[derive(Debug, Clone)]
pub struct PlanCase {
    /// Index into [`Plan::constraint_families`].
    pub family: usize,
    /// Per index dimension: first and last index (equal for a fixed index like `[j, 1]`).
    pub dims: Vec<(i64, i64)>,
    /// The residual expressions (graph `Var` node `a` is input `a`).
    pub graph: Graph,
    /// Residual node ids (1 or 2).
    pub rows: Vec<u32>,
    /// The inputs, in the graph's variable order.
    pub inputs: Vec<PlanInput>,
    /// Whether every instance reads an unknown (a measured input or a free one without held
    /// members); when not, each instance must be checked (see [`Plan::reads_unknown`]).
    pub always_unknown: bool,
}

impl PlanCase {
    /// Number of instances.
    pub fn len(&self) -> usize {
        self.dims.iter().map(|&(lo, hi)| dim_len(lo, hi)).product()
    }

    /// Whether the case has no instance.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

/// A model laid out for stamping (see the module docs).
#[derive(Debug, Clone)]
pub struct Plan {
    /// Declared families, in declaration order.
    pub families: Vec<PlanFamily>,
    /// Scalar variables of all families together.
    pub num_vars: usize,
    /// Constraint families (declaration order).
    pub constraint_families: Vec<ProgConstraintFamily>,
    /// Compiled cases, in declaration order.
    pub cases: Vec<PlanCase>,
    /// Parameter values used.
    pub params: Vec<(String, i64)>,
}

impl Plan {
    /// The family of a name.
    pub fn family(&self, name: &str) -> Option<&PlanFamily> {
        self.families.iter().find(|f| f.name == name)
    }

    /// The family and member of a variable.
    pub fn member_of(&self, var: usize) -> Option<(&PlanFamily, usize, usize)> {
        let f = self
            .families
            .iter()
            .rev()
            .find(|f| f.first_var <= var && var < f.first_var + f.len() * f.rows)?;
        let off = var - f.first_var;
        Some((f, off / f.rows, off % f.rows))
    }

    /// The name of a variable, made when shown: `alpha[3, 1]`, `x[2, 0].y`.
    pub fn member_name(&self, var: usize) -> String {
        let Some((f, k, c)) = self.member_of(var) else {
            return format!("#{var}");
        };
        let mut s = f.name.clone();
        if !f.dims.is_empty() {
            s.push_str(&super::index_text(&f.index(k)));
        }
        if f.rows == 2 {
            s.push_str(if c == 0 { ".x" } else { ".y" });
        }
        s
    }

    /// Call `f` with every instance's index (row-major over the case's dims) and the
    /// variables of its inputs, stepping the members by index arithmetic. Stops at the first
    /// error `f` returns.
    pub fn stamp<E>(
        &self,
        case: &PlanCase,
        mut f: impl FnMut(&[i64], &[usize]) -> Result<(), E>,
    ) -> Result<(), E> {
        let n = case.len();
        if n == 0 {
            return Ok(());
        }
        let mut members: Vec<i64> = case.inputs.iter().map(|i| i.base).collect();
        let mut at: Vec<i64> = case.dims.iter().map(|d| d.0).collect();
        let mut vars = vec![0usize; case.inputs.len()];
        // Per input: the variable of member 0's component, and the scalars per member.
        let place: Vec<(usize, usize)> = case
            .inputs
            .iter()
            .map(|i| {
                let f = &self.families[i.family];
                (f.first_var + i.comp, f.rows)
            })
            .collect();
        for pos in 0..n {
            if pos > 0 {
                // Next index, row-major; the members follow by their steps.
                for d in (0..at.len()).rev() {
                    let (lo, hi) = case.dims[d];
                    if at[d] < hi {
                        at[d] += 1;
                        for (m, inp) in members.iter_mut().zip(&case.inputs) {
                            *m += inp.step[d];
                        }
                        break;
                    }
                    for (m, inp) in members.iter_mut().zip(&case.inputs) {
                        *m -= inp.step[d] * (hi - lo);
                    }
                    at[d] = lo;
                }
            }
            for ((v, &m), &(first, rows)) in vars.iter_mut().zip(&members).zip(&place) {
                *v = first + m as usize * rows;
            }
            f(&at, &vars)?;
        }
        Ok(())
    }

    /// Whether an instance of `case` with input variables `vars` reads an unknown (instances
    /// that read only known values are constant constraints, which the general expansion
    /// checks).
    pub fn reads_unknown(&self, case: &PlanCase, vars: &[usize]) -> bool {
        case.always_unknown
            || case.inputs.iter().zip(vars).any(|(inp, &v)| {
                let f = &self.families[inp.family];
                f.is_unknown((v - f.first_var) / f.rows)
            })
    }
}

/// An affine integer function of a case's indices: `c + sum_d coef[d] * i[d]`.
#[derive(Debug, Clone, PartialEq, Eq)]
struct Aff {
    c: i128,
    coef: Vec<i128>,
}

impl Aff {
    fn konst(c: i128, n: usize) -> Self {
        Self {
            c,
            coef: vec![0; n],
        }
    }

    fn is_const(&self) -> bool {
        self.coef.iter().all(|&x| x == 0)
    }

    fn at(&self, i: &[i64]) -> i128 {
        self.c
            + self
                .coef
                .iter()
                .zip(i)
                .map(|(a, &b)| a * i128::from(b))
                .sum::<i128>()
    }

    /// Smallest and largest value over the box `dims`.
    fn extremes(&self, dims: &[(i64, i64)]) -> (i128, i128) {
        let (mut lo, mut hi) = (self.c, self.c);
        for (&a, &(l, h)) in self.coef.iter().zip(dims) {
            let (x, y) = (a * i128::from(l), a * i128::from(h));
            lo += x.min(y);
            hi += x.max(y);
        }
        (lo, hi)
    }

    fn combine(mut self, o: &Aff, sign: i128) -> Option<Self> {
        self.c = self.c.checked_add(sign * o.c)?;
        for (a, b) in self.coef.iter_mut().zip(&o.coef) {
            *a = a.checked_add(sign * b)?;
        }
        Some(self)
    }

    fn scale(mut self, k: i128) -> Option<Self> {
        self.c = self.c.checked_mul(k)?;
        for a in &mut self.coef {
            *a = a.checked_mul(k)?;
        }
        Some(self)
    }
}

/// Bindings for the affine walk: the case's index variables (affine unit functions) and a
/// function's integer parameters (affine) and value parameters.
#[derive(Default)]
struct AEnv<'e> {
    ints: Vec<(&'e str, Aff)>,
    vals: Vec<&'e str>,
}

/// Plan a model (see the module docs). `None` when the model or its data are not of that
/// form or anything would be diagnosed.
pub fn expand_plan(m: &CheckedModel, inputs: &Inputs) -> Option<Plan> {
    if !m.lets.is_empty() || m.constraints.iter().any(|c| c.rel != Relation::Eq) {
        return None;
    }
    for f in &m.families {
        if f.bounds.is_some()
            || (f.role == Role::Free
                && f.init.is_some()
                && !inputs.families.contains_key(&f.name.name))
        {
            return None;
        }
    }
    if !m.constraints.iter().all(|c| {
        c.cases
            .iter()
            .all(super::stamp::index_vars_only_in_subscripts)
    }) {
        return None;
    }
    let mut ex = Ex::new(m, inputs, Formulation::Lifted, false);
    ex.lean = true;
    if !ex.prepare() || !ex.diags.is_empty() {
        return None;
    }
    // Layout, and the data's lengths.
    let mut families = Vec::with_capacity(m.families.len());
    let mut plan_of: HashMap<usize, usize> = HashMap::new();
    let mut next = 0usize;
    for (fi, f) in m.families.iter().enumerate() {
        let (_, inst) = ex.fams.get(f.name.name.as_str())?;
        let rows = if f.kind == crate::lang::ast::Kind::Point {
            2
        } else {
            1
        };
        let count: usize = inst.dims.iter().map(|&(lo, hi)| dim_len(lo, hi)).product();
        let scalars = count.checked_mul(rows)?;
        match inputs.families.get(&f.name.name) {
            Some(d) => {
                if d.values.len() != scalars
                    || (f.role == Role::Measured && d.variances.len() != scalars)
                {
                    return None;
                }
            }
            // Only a free family may go without data (it starts at 0); declaring the others
            // without data was diagnosed.
            None if f.role == Role::Free => {}
            None => return None,
        }
        let held = inputs.held.contains(&f.name.name);
        plan_of.insert(fi, families.len());
        families.push(PlanFamily {
            name: f.name.name.clone(),
            role: f.role,
            rows,
            dims: inst.dims.clone(),
            first_var: next,
            held: if held && f.role == Role::Free {
                (0..count).collect()
            } else {
                inst.held.clone()
            },
        });
        next = next.checked_add(scalars)?;
    }
    let mut cases = Vec::new();
    for (ci, c) in m.constraints.iter().enumerate() {
        let mut boxes: Vec<Vec<(i64, i64)>> = Vec::new();
        for case in &c.cases {
            let pc = ex.plan_case(ci, case, &families, &plan_of)?;
            if boxes.iter().any(|b| super::stamp::overlap(b, &pc.dims)) {
                return None;
            }
            boxes.push(pc.dims.clone());
            cases.push(pc);
        }
    }
    if !ex.diags.is_empty() {
        return None;
    }
    Some(Plan {
        families,
        num_vars: next,
        constraint_families: std::mem::take(&mut ex.families),
        cases,
        params: ex.param_list(),
    })
}

impl<'a> Ex<'a> {
    /// Compile one case from its first instance and find each input's affine member map.
    fn plan_case(
        &mut self,
        ci: usize,
        case: &'a crate::lang::ast::Case,
        families: &[PlanFamily],
        plan_of: &HashMap<usize, usize>,
    ) -> Option<PlanCase> {
        let nd = case.pat.len();
        let mut dims = Vec::with_capacity(nd);
        let mut aenv = AEnv::default();
        let mut env = Env::default();
        for (d, p) in case.pat.iter().enumerate() {
            match p {
                IndexPat::At(e) => {
                    let i = self.int(e, &Env::default())?;
                    dims.push((i, i));
                }
                IndexPat::Over { var, range } => {
                    let b = self.range_bounds(range)?;
                    dims.push(b);
                    let mut unit = Aff::konst(0, nd);
                    unit.coef[d] = 1;
                    aenv.ints.push((var.name.as_str(), unit));
                    env.ints.push((var.name.as_str(), b.0));
                }
            }
        }
        let count: usize = dims.iter().map(|&(lo, hi)| dim_len(lo, hi)).product();
        if count == 0 {
            return Some(PlanCase {
                family: ci,
                dims,
                graph: Graph::default(),
                rows: Vec::new(),
                inputs: Vec::new(),
                always_unknown: true,
            });
        }
        let lhs = case.lhs.as_ref()?;
        // The first instance, over inputs, in a graph of its own.
        let global = std::mem::take(&mut self.g);
        self.stamping = Some(Stamping::default());
        let rows = self.case_rows(lhs, &case.rhs, case.rel, &env);
        let stamping = self.stamping.take().unwrap_or_default();
        let graph = std::mem::replace(&mut self.g, global);
        let rows = rows?;
        // The members the first instance reads (walk order) and their affine maps.
        let mut refs = Vec::new();
        self.refs(lhs, &env, &mut refs, 0)?;
        self.refs(&case.rhs, &env, &mut refs, 0)?;
        let mut maps = Vec::new();
        self.affine_refs(lhs, &aenv, &mut maps, 0, nd)?;
        self.affine_refs(&case.rhs, &aenv, &mut maps, 0, nd)?;
        if maps.len() != refs.len() {
            return None;
        }
        let first: Vec<i64> = dims.iter().map(|d| d.0).collect();
        let last: Vec<i64> = dims.iter().map(|d| d.1).collect();
        // Per distinct member of the first instance: its map; every read of it must agree.
        let mut member_map: HashMap<(usize, usize), &Vec<Aff>> = HashMap::new();
        for (r, (fi, map)) in refs.iter().zip(&maps) {
            if r.0 != *fi {
                return None;
            }
            let pf = &families[*plan_of.get(fi)?];
            // The map must name the member the walk found, and stay in the family's range
            // over the whole box.
            let at: Vec<i64> = map
                .iter()
                .map(|a| i64::try_from(a.at(&first)).ok())
                .collect::<Option<_>>()?;
            if pf.member(&at) != Some(r.1) {
                return None;
            }
            for (a, &(lo, hi)) in map.iter().zip(&pf.dims) {
                let (amin, amax) = a.extremes(&dims);
                if amin < i128::from(lo) || amax > i128::from(hi) {
                    return None;
                }
            }
            match member_map.get(r) {
                Some(prev) if *prev != map => return None,
                Some(_) => {}
                None => {
                    member_map.insert(*r, map);
                }
            }
        }
        // Distinct members of one family are different members in every instance: they
        // differ by a constant, or in some dimension their difference keeps one sign over the
        // whole box (`x[r, 0]` and `x[r, k]` for `k in 1..T`).
        let members: Vec<(&(usize, usize), &&Vec<Aff>)> = member_map.iter().collect();
        for (a, (ra, ma)) in members.iter().enumerate() {
            for (rb, mb) in &members[a + 1..] {
                if ra.0 == rb.0 && ma.iter().zip(mb.iter()).any(|(x, y)| x.coef != y.coef) {
                    let apart = ma.iter().zip(mb.iter()).any(|(x, y)| {
                        x.clone().combine(y, -1).is_some_and(|d| {
                            let (lo, hi) = d.extremes(&dims);
                            lo > 0 || hi < 0
                        })
                    });
                    if !apart {
                        return None;
                    }
                }
            }
        }
        // Inputs: flat member = base + sum step * (i - lo).
        let mut inputs = Vec::with_capacity(stamping.inputs.len());
        let mut always_unknown = false;
        for &(fi, k, c) in &stamping.inputs {
            let pf_i = *plan_of.get(&fi)?;
            let pf = &families[pf_i];
            let map = member_map.get(&(fi, k))?;
            // Row-major strides of the family.
            let mut stride = vec![1i128; pf.dims.len()];
            for d in (0..pf.dims.len().saturating_sub(1)).rev() {
                let (lo, hi) = pf.dims[d + 1];
                stride[d] = stride[d + 1] * dim_len(lo, hi) as i128;
            }
            let step: Vec<i64> = (0..nd)
                .map(|d| {
                    let s: i128 = map.iter().zip(&stride).map(|(a, s)| a.coef[d] * s).sum();
                    i64::try_from(s).ok()
                })
                .collect::<Option<_>>()?;
            let base = i64::try_from(k).ok()?;
            // The last instance's member, by the maps and by the steps, must agree.
            let at_last: Vec<i64> = map
                .iter()
                .map(|a| i64::try_from(a.at(&last)).ok())
                .collect::<Option<_>>()?;
            let by_step = base
                + step
                    .iter()
                    .zip(dims.iter())
                    .map(|(s, &(lo, hi))| s * (hi - lo))
                    .sum::<i64>();
            if pf.member(&at_last) != usize::try_from(by_step).ok() {
                return None;
            }
            always_unknown |= match pf.role {
                Role::Measured => true,
                Role::Free => pf.held.is_empty(),
                Role::Fixed | Role::Data => false,
            };
            inputs.push(PlanInput {
                family: pf_i,
                comp: c,
                base,
                step,
            });
        }
        if inputs.is_empty() {
            return None;
        }
        Some(PlanCase {
            family: ci,
            dims,
            graph,
            rows,
            inputs,
            always_unknown,
        })
    }

    /// The family members an expression reads, in the walk order of [`Ex::refs`], each as
    /// (family, affine map per family dimension). `None` when a subscript is not affine.
    fn affine_refs(
        &mut self,
        e: &Expr,
        env: &AEnv<'_>,
        out: &mut Vec<(usize, Vec<Aff>)>,
        depth: usize,
        nd: usize,
    ) -> Option<()> {
        match &e.kind {
            ExprKind::Num { .. } => Some(()),
            ExprKind::Name(id) => {
                let n = id.name.as_str();
                if env.ints.iter().any(|v| v.0 == n)
                    || env.vals.contains(&n)
                    || self.params.contains_key(n)
                {
                    return Some(());
                }
                if let Some((fi, _)) = self.fams.get(n) {
                    out.push((*fi, Vec::new()));
                }
                Some(())
            }
            ExprKind::Index(id, idx) => {
                let maps: Vec<Aff> = idx
                    .iter()
                    .map(|x| self.aff(x, env, nd))
                    .collect::<Option<_>>()?;
                let (fi, _) = self.fams.get(id.name.as_str())?;
                out.push((*fi, maps));
                Some(())
            }
            ExprKind::Tuple(a, b) | ExprKind::Bin(_, a, b) => {
                self.affine_refs(a, env, out, depth, nd)?;
                self.affine_refs(b, env, out, depth, nd)
            }
            ExprKind::Neg(a) | ExprKind::Component(a, _) => {
                self.affine_refs(a, env, out, depth, nd)
            }
            ExprKind::Call(f, args) => {
                let m = self.m;
                let Some(fd) = m.functions.iter().find(|d| d.name.name == f.name) else {
                    for a in args {
                        self.affine_refs(a, env, out, depth, nd)?;
                    }
                    return Some(());
                };
                if fd.params.len() != args.len() || depth >= MAX_CALL_DEPTH {
                    return None;
                }
                let mut inner = AEnv::default();
                for (p, a) in fd.params.iter().zip(args) {
                    let is_int =
                        |n: &str| env.ints.iter().any(|v| v.0 == n) || self.params.contains_key(n);
                    if int_like(a, &is_int) {
                        let v = self.aff(a, env, nd)?;
                        inner.ints.push((p.name.as_str(), v));
                    } else {
                        self.affine_refs(a, env, out, depth, nd)?;
                        inner.vals.push(p.name.as_str());
                    }
                }
                self.affine_refs(&fd.body, &inner, out, depth + 1, nd)
            }
        }
    }

    /// An integer subscript as an affine function of the case's indices.
    fn aff(&self, e: &Expr, env: &AEnv<'_>, nd: usize) -> Option<Aff> {
        match &e.kind {
            ExprKind::Num {
                value,
                integer: true,
                unit: None,
                ..
            } if value.abs() <= 1e15 => Some(Aff::konst(*value as i128, nd)),
            ExprKind::Name(id) => {
                if let Some((_, a)) = env.ints.iter().find(|v| v.0 == id.name) {
                    return Some(a.clone());
                }
                if env.vals.contains(&id.name.as_str()) {
                    return None;
                }
                self.params
                    .get(id.name.as_str())
                    .map(|&p| Aff::konst(i128::from(p), nd))
            }
            ExprKind::Neg(a) => self.aff(a, env, nd)?.scale(-1),
            ExprKind::Bin(op, a, b) => {
                let (x, y) = (self.aff(a, env, nd)?, self.aff(b, env, nd)?);
                match op {
                    BinOp::Add => x.combine(&y, 1),
                    BinOp::Sub => x.combine(&y, -1),
                    BinOp::Mul if y.is_const() => x.scale(y.c),
                    BinOp::Mul if x.is_const() => y.scale(x.c),
                    _ => None,
                }
            }
            _ => None,
        }
    }
}

/// A family's name and, per dimension, its first and last index.
pub type FamilyDims = (String, Vec<(i64, i64)>);

/// The index ranges (first and last index per dimension) of every declared family for the
/// given parameter values, in declaration order; `None` when a parameter is missing or a
/// range cannot be evaluated (the expansion diagnoses it).
pub fn family_dims(m: &CheckedModel, params: &HashMap<String, i64>) -> Option<Vec<FamilyDims>> {
    let inputs = Inputs {
        params: params.clone(),
        ..Inputs::default()
    };
    let mut ex = Ex::new(m, &inputs, Formulation::Lifted, true);
    for p in &m.params {
        ex.params
            .insert(p.name.name.as_str(), *params.get(&p.name.name)?);
    }
    m.families
        .iter()
        .map(|f| {
            let dims = f
                .ranges
                .iter()
                .map(|r| ex.range_bounds(r))
                .collect::<Option<Vec<_>>>()?;
            Some((f.name.name.clone(), dims))
        })
        .collect()
}

/// The number of instances of a model for the given parameter values (declared families, let
/// cases and constraint cases together, as the instance caps count them); `None` when a
/// parameter is missing.
pub fn instance_count(m: &CheckedModel, params: &HashMap<String, i64>) -> Option<i128> {
    let inputs = Inputs {
        params: params.clone(),
        ..Inputs::default()
    };
    let mut ex = Ex::new(m, &inputs, Formulation::Lifted, true);
    for p in &m.params {
        ex.params
            .insert(p.name.name.as_str(), *params.get(&p.name.name)?);
    }
    Some(
        ex.instance_parts()
            .iter()
            .map(|&(n, _)| n.min(i128::from(i64::MAX)))
            .sum(),
    )
}
