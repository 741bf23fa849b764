//! Stamped expansion: each constraint case is evaluated once, for its first index, into a
//! small expression graph over *inputs* (the family members it reads), and every other
//! instance only evaluates the case's subscripts (integer arithmetic on the index) to find
//! which members fill those inputs. No per-instance expression nodes, no global hash-consing:
//! a grove of a million trees expands in the time it takes to look its members up.
//!
//! It applies to models without lets and without inequalities whose cases use their index
//! variables only inside subscripts (so that a case's arithmetic is the same for every
//! instance). Every instance is checked to read its inputs as the first one does (the same
//! member wherever the first instance read one member twice, different members elsewhere);
//! anything else, and anything that would be diagnosed (an index outside a family's range,
//! overlapping cases, an instance reading only known values), makes [`expand_stamped`]
//! return `None`, and the caller runs [`super::expand`], which reports or handles it.

use std::collections::HashMap;

use super::{
    Env, Ex, Formulation, Inputs, MAX_CALL_DEPTH, ProgVar, Program, StampedCase, Stamping, Val,
    VarRole, dim_len, flatten_index,
};
use crate::lang::ast::{Case, Expr, ExprKind, IndexPat, Relation};
use crate::lang::check::{CheckedModel, int_like};
use crate::lang::graph::{Graph, Op};

/// Expand a model by stamping compiled cases (see the module docs). `None` when the model is
/// not of that form or anything would be diagnosed; [`super::expand`] then gives the same
/// problem (or the diagnostics) the general way.
pub fn expand_stamped(m: &CheckedModel, inputs: &Inputs) -> Option<Program> {
    if !m.lets.is_empty() || m.constraints.iter().any(|c| c.rel != Relation::Eq) {
        return None;
    }
    if !m
        .constraints
        .iter()
        .all(|c| c.cases.iter().all(index_vars_only_in_subscripts))
    {
        return None;
    }
    let mut ex = Ex::new(m, inputs, Formulation::Lifted, false);
    if !ex.prepare() || !ex.diags.is_empty() {
        return None;
    }
    let mut known: HashMap<(usize, usize, usize), u32> = HashMap::new();
    let mut stamped = Vec::new();
    for (ci, c) in m.constraints.iter().enumerate() {
        let mut boxes: Vec<Vec<(i64, i64)>> = Vec::new();
        for case in &c.cases {
            let s = ex.stamp_case(ci, case, &mut known)?;
            // Overlapping cases are diagnosed by the general expansion.
            if boxes.iter().any(|b| overlap(b, &s.dims)) {
                return None;
            }
            boxes.push(s.dims.clone());
            stamped.push(s);
        }
    }
    if !ex.diags.is_empty() {
        return None;
    }
    let outputs = ex.outputs();
    Some(Program {
        graph: std::mem::take(&mut ex.g),
        vars: std::mem::take(&mut ex.vars),
        constraint_families: std::mem::take(&mut ex.families),
        instances: Vec::new(),
        outputs,
        params: ex.param_list(),
        formulation: Formulation::Lifted,
        stamped,
    })
}

pub(super) fn overlap(a: &[(i64, i64)], b: &[(i64, i64)]) -> bool {
    a.len() == b.len()
        && a.iter()
            .zip(b)
            .all(|(&(alo, ahi), &(blo, bhi))| alo <= bhi && blo <= ahi)
}

/// Whether the case's index variables appear only inside subscripts (a use as a value, or
/// as an argument of a user function, would make its arithmetic depend on the instance).
pub(super) fn index_vars_only_in_subscripts(case: &Case) -> bool {
    let vars: Vec<&str> = case
        .pat
        .iter()
        .filter_map(|p| match p {
            IndexPat::Over { var, .. } => Some(var.name.as_str()),
            IndexPat::At(_) => None,
        })
        .collect();
    fn ok(e: &Expr, vars: &[&str]) -> bool {
        match &e.kind {
            ExprKind::Num { .. } => true,
            ExprKind::Name(id) => !vars.contains(&id.name.as_str()),
            // Subscripts may use the index freely, but not read data (a member chosen by a
            // data value is not at a fixed offset from the instance's index).
            ExprKind::Index(_, idx) => !idx.iter().any(reads_member),
            ExprKind::Tuple(a, b) | ExprKind::Bin(_, a, b) => ok(a, vars) && ok(b, vars),
            ExprKind::Neg(a) | ExprKind::Component(a, _) => ok(a, vars),
            // obs/sigma read per-instance data as constants of the compiled case.
            ExprKind::Call(f, args) => {
                f.name != "obs" && f.name != "sigma" && args.iter().all(|a| ok(a, vars))
            }
        }
    }
    case.lhs.as_ref().is_some_and(|l| ok(l, &vars)) && ok(&case.rhs, &vars)
}

/// Whether an index expression reads a family member (a data subscript).
fn reads_member(e: &Expr) -> bool {
    match &e.kind {
        ExprKind::Index(..) => true,
        ExprKind::Neg(a) => reads_member(a),
        ExprKind::Bin(_, a, b) => reads_member(a) || reads_member(b),
        _ => false,
    }
}

impl<'a> Ex<'a> {
    /// Compile one case from its first instance and stamp every instance's inputs.
    fn stamp_case(
        &mut self,
        ci: usize,
        case: &'a Case,
        known: &mut HashMap<(usize, usize, usize), u32>,
    ) -> Option<StampedCase> {
        let mut dims = Vec::with_capacity(case.pat.len());
        let mut names = Vec::with_capacity(case.pat.len());
        for p in &case.pat {
            match p {
                IndexPat::At(e) => {
                    let i = self.int(e, &Env::default())?;
                    dims.push((i, i));
                    names.push(None);
                }
                IndexPat::Over { var, range } => {
                    dims.push(self.range_bounds(range)?);
                    names.push(Some(var.name.as_str()));
                }
            }
        }
        let count: usize = dims.iter().map(|&(lo, hi)| dim_len(lo, hi)).product();
        let empty = StampedCase {
            family: ci,
            dims: dims.clone(),
            graph: Graph::default(),
            rows: Vec::new(),
            inputs: 0,
            vars: Vec::new(),
        };
        if count == 0 {
            return Some(empty);
        }
        let lhs = case.lhs.as_ref()?;
        let mut env = Env::default();
        let mut at: Vec<i64> = dims.iter().map(|d| d.0).collect();
        for (name, &i) in names.iter().zip(&at) {
            if let Some(n) = name {
                env.ints.push((n, i));
            }
        }
        // The first instance, over inputs, in a graph of its own.
        let global = std::mem::take(&mut self.g);
        self.stamping = Some(Stamping::default());
        let rows = self.case_rows(lhs, &case.rhs, case.rel, &env);
        let stamping = self.stamping.take().unwrap_or_default();
        let graph = std::mem::replace(&mut self.g, global);
        let rows = rows?;
        let n_inputs = stamping.inputs.len();
        // Which input (slot) each member reference of the case fills, in walk order.
        let mut refs = Vec::new();
        self.refs(lhs, &env, &mut refs, 0)?;
        self.refs(&case.rhs, &env, &mut refs, 0)?;
        let mut slot_of: Vec<usize> = Vec::with_capacity(refs.len());
        for r in &refs {
            let first = stamping.inputs.iter().position(|&(f, k, _)| (f, k) == *r)?;
            slot_of.push(first);
        }
        // Slots: the first input of each distinct member.
        let slots: Vec<usize> = (0..n_inputs)
            .filter(|&i| stamping.inputs[i].2 == 0)
            .collect();
        let mut vars = Vec::with_capacity(count * n_inputs);
        let mut member: Vec<Option<(usize, usize)>> = vec![None; n_inputs];
        for k in 0..count {
            if k > 0 {
                // Next index, row-major.
                for d in (0..dims.len()).rev() {
                    if at[d] < dims[d].1 {
                        at[d] += 1;
                        break;
                    }
                    at[d] = dims[d].0;
                }
                let mut e = 0;
                for (name, &i) in names.iter().zip(&at) {
                    if name.is_some() {
                        env.ints[e].1 = i;
                        e += 1;
                    }
                }
                refs.clear();
                self.refs(lhs, &env, &mut refs, 0)?;
                self.refs(&case.rhs, &env, &mut refs, 0)?;
                if refs.len() != slot_of.len() {
                    return None;
                }
            }
            member.iter_mut().for_each(|m| *m = None);
            for (r, &s) in refs.iter().zip(&slot_of) {
                match member[s] {
                    None => member[s] = Some(*r),
                    Some(prev) if prev == *r => {}
                    Some(_) => return None,
                }
            }
            // Distinct slots read distinct members.
            for (a, &sa) in slots.iter().enumerate() {
                for &sb in &slots[a + 1..] {
                    if member[sa].is_some() && member[sa] == member[sb] {
                        return None;
                    }
                }
            }
            let start = vars.len();
            let mut any_unknown = false;
            for (i, &(_, _, c)) in stamping.inputs.iter().enumerate() {
                // The slot of input i is its member's first input.
                let s = i - c;
                let (f, mk) = member[s]?;
                let (v, unknown) = self.member_var(f, mk, c, known)?;
                any_unknown |= unknown;
                vars.push(v);
            }
            if !any_unknown && vars.len() > start {
                // Reads only known values: a constant constraint, checked the general way.
                return None;
            }
        }
        Some(StampedCase {
            graph,
            rows,
            inputs: n_inputs,
            vars,
            ..empty
        })
    }

    /// The residual rows of a constraint (as [`Ex::run`] builds them).
    pub(super) fn case_rows(
        &mut self,
        lhs: &Expr,
        rhs: &Expr,
        rel: Relation,
        env: &Env<'_>,
    ) -> Option<Vec<u32>> {
        let (l, r) = (self.eval(lhs, env)?, self.eval(rhs, env)?);
        let (l, r) = if rel == Relation::Ge { (r, l) } else { (l, r) };
        Some(match (l, r) {
            (Val::P(a, b), Val::P(c, d)) => {
                vec![self.g.bin(Op::Sub, a, c), self.g.bin(Op::Sub, b, d)]
            }
            (l, r) => {
                let (a, b) = (self.scalar(l)?, self.scalar(r)?);
                vec![self.g.bin(Op::Sub, a, b)]
            }
        })
    }

    /// The program variable of component `c` of member `k` of family `f`, and whether it is
    /// unknown (measured or free). Known members (fixed, data, held) get a [`VarRole::Fixed`]
    /// variable, made once.
    fn member_var(
        &mut self,
        f: usize,
        k: usize,
        c: usize,
        known: &mut HashMap<(usize, usize, usize), u32>,
    ) -> Option<(u32, bool)> {
        let name = self.m.families[f].name.name.as_str();
        let (_, inst) = self.fams.get(name)?;
        let node = match inst.nodes.get(k)? {
            Val::S(n) if c == 0 => *n,
            Val::P(x, y) => {
                if c == 0 {
                    *x
                } else {
                    *y
                }
            }
            _ => return None,
        };
        let nd = *self.g.node(node);
        if nd.op == Op::Var {
            return Some((nd.a, true));
        }
        if let Some(&v) = known.get(&(f, k, c)) {
            return Some((v, false));
        }
        let dims = inst.dims.clone();
        let rows = if matches!(inst.nodes[k], Val::P(..)) {
            2
        } else {
            1
        };
        let idx = if dims.is_empty() {
            String::new()
        } else {
            super::index_text(&super::unflatten(&dims, k))
        };
        let suffix = match (rows, c) {
            (2, 0) => ".x",
            (2, _) => ".y",
            _ => "",
        };
        let v = self.vars.len() as u32;
        self.vars.push(ProgVar {
            name: format!("{name}{idx}{suffix}"),
            role: VarRole::Fixed,
            value: nd.c,
            variance: 0.0,
            bounds: None,
        });
        known.insert((f, k, c), v);
        Some((v, false))
    }

    /// The family members an expression reads, in walk order (user functions followed), as
    /// (family, member). `None` when a subscript fails or leaves its family's range.
    pub(super) fn refs(
        &mut self,
        e: &Expr,
        env: &Env<'_>,
        out: &mut Vec<(usize, usize)>,
        depth: usize,
    ) -> Option<()> {
        match &e.kind {
            ExprKind::Num { .. } => Some(()),
            ExprKind::Name(id) => {
                if env.int(&id.name).is_some()
                    || env.val(&id.name).is_some()
                    || self.params.contains_key(id.name.as_str())
                {
                    return Some(());
                }
                if let Some((fi, _)) = self.fams.get(id.name.as_str()) {
                    out.push((*fi, 0));
                }
                Some(())
            }
            ExprKind::Index(id, idx) => {
                let i = self.ints(idx, env)?;
                let (fi, inst) = self.fams.get(id.name.as_str())?;
                if i.len() != inst.dims.len() {
                    return None;
                }
                let k = flatten_index(&inst.dims, &i)?;
                out.push((*fi, k));
                Some(())
            }
            ExprKind::Tuple(a, b) | ExprKind::Bin(_, a, b) => {
                self.refs(a, env, out, depth)?;
                self.refs(b, env, out, depth)
            }
            ExprKind::Neg(a) | ExprKind::Component(a, _) => self.refs(a, env, out, depth),
            ExprKind::Call(f, args) => {
                let m = self.m;
                let Some(fd) = m.functions.iter().find(|d| d.name.name == f.name) else {
                    for a in args {
                        self.refs(a, env, out, depth)?;
                    }
                    return Some(());
                };
                if fd.params.len() != args.len() || depth >= MAX_CALL_DEPTH {
                    return None;
                }
                // As `Ex::eval`: integer arguments are bound as integers, the others are
                // walked here and stand for a value in the body.
                let mut inner = Env::default();
                for (p, a) in fd.params.iter().zip(args) {
                    let is_int = |n: &str| {
                        env.int(n).is_some()
                            || matches!(env.val(n), Some(Val::Int(_)))
                            || self.params.contains_key(n)
                    };
                    let v = if int_like(a, &is_int) {
                        Val::Int(self.int(a, env)?)
                    } else {
                        self.refs(a, env, out, depth)?;
                        Val::S(0)
                    };
                    inner.vals.push((p.name.as_str(), v));
                }
                self.refs(&fd.body, &inner, out, depth + 1)
            }
        }
    }

    /// A family member read while a case is compiled for stamping: its input node(s).
    pub(super) fn stamp_input(&mut self, fi: usize, k: usize, v: &Val) -> Option<Val> {
        let st = self.stamping.as_mut()?;
        if let Some(x) = st.slots.get(&(fi, k)) {
            return Some(x.clone());
        }
        let comps = match v {
            Val::S(_) => 1,
            Val::P(..) => 2,
            Val::Int(_) => return Some(v.clone()),
        };
        let mut nodes = [0u32; 2];
        for (c, node) in nodes.iter_mut().enumerate().take(comps) {
            let i = st.inputs.len() as u32;
            st.inputs.push((fi, k, c));
            *node = self.g.var(i, 0.0);
        }
        let val = if comps == 2 {
            Val::P(nodes[0], nodes[1])
        } else {
            Val::S(nodes[0])
        };
        st.slots.insert((fi, k), val.clone());
        Some(val)
    }
}
