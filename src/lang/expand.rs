//! Expansion of a checked model for concrete parameter values into a scalar expression graph:
//! one variable per measured or free scalar (and, in the lifted formulation, per let value),
//! and one list of residual nodes per constraint instance. Index-range errors, undefined let
//! indices, circular lets and duplicate cases are found here.

use std::collections::HashMap;

use super::ast::{BinOp, Case, Expr, ExprKind, IndexPat, Range, Relation, Role};
use super::check::{CheckedModel, FUNCTIONS, Ty, unit_factor};
use super::diag::{Diagnostic, Span};
use super::graph::{Graph, Op};

/// How `let` values enter the problem.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Formulation {
    /// Lets are substituted: constraints read only measured and free quantities (the paper's
    /// formulation; constraint arity grows with the recursion depth).
    Inline,
    /// Every non-constant let value becomes a free variable with its defining constraint
    /// (every constraint is local, the KKT matrix is banded). The default.
    #[default]
    Lifted,
}

/// Values of one family (flat: `rows` numbers per instance, instances in index order).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct FamilyValues {
    /// Observations (measured), initial values (free) or values (fixed, data).
    pub values: Vec<f64>,
    /// Variances (measured only), same layout.
    pub variances: Vec<f64>,
}

/// Parameter values and family values for an expansion.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Inputs {
    /// Parameter values.
    pub params: HashMap<String, i64>,
    /// Values per family name. Missing free families start at 0; in checking mode
    /// (`check_only`), missing families of every role get placeholder values.
    pub families: HashMap<String, FamilyValues>,
}

/// Role of a program variable.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum VarRole {
    /// A measured quantity (observation and variance).
    Measured,
    /// A free unknown.
    Free,
    /// A lifted let value.
    Lifted,
}

/// A scalar variable of the expanded program.
#[derive(Debug, Clone, PartialEq)]
pub struct ProgVar {
    /// Name, e.g. `alpha[3]`, `p[2].x`.
    pub name: String,
    /// Role.
    pub role: VarRole,
    /// Observation (measured) or initial value.
    pub value: f64,
    /// Variance (measured only, else 0).
    pub variance: f64,
    /// Bounds `(lower, upper)` from the family's `in [lower, upper]`.
    pub bounds: Option<(f64, f64)>,
}

/// One constraint instance: residual nodes that must vanish.
#[derive(Debug, Clone, PartialEq)]
pub struct Instance {
    /// Index into [`Program::constraint_families`].
    pub family: usize,
    /// Index value, if the family is indexed.
    pub index: Option<i64>,
    /// Residual node ids (1 or 2).
    pub rows: Vec<u32>,
}

/// A constraint family of the program (declared, or the definitions of a lifted let).
#[derive(Debug, Clone, PartialEq)]
pub struct ProgConstraintFamily {
    /// Name (for lifted lets, the let's name).
    pub name: String,
    /// Whether it is the defining constraint of a lifted let.
    pub definition: bool,
    /// Whether its instances are inequalities `row <= 0` (declared `<=` or `>=`; the rows
    /// are `lhs - rhs`, respectively `rhs - lhs`).
    pub inequality: bool,
}

/// What kind of quantity a reported family holds.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum OutputRole {
    /// A declared family.
    Declared(Role),
    /// A let.
    Let,
}

/// A family's values, for reporting: per instance, its index and node ids (1 or 2 rows).
#[derive(Debug, Clone, PartialEq)]
pub struct Output {
    /// Name.
    pub name: String,
    /// Role.
    pub role: OutputRole,
    /// Its type.
    pub ty: Ty,
    /// Whether it is indexed.
    pub indexed: bool,
    /// Instances.
    pub entries: Vec<(Option<i64>, Vec<u32>)>,
}

/// An expanded model.
#[derive(Debug, Clone)]
pub struct Program {
    /// The expression graph.
    pub graph: Graph,
    /// Variables (graph `Var` nodes refer to these by index).
    pub vars: Vec<ProgVar>,
    /// Constraint families (declared first, then lifted-let definitions).
    pub constraint_families: Vec<ProgConstraintFamily>,
    /// Constraint instances.
    pub instances: Vec<Instance>,
    /// Families and lets for reporting.
    pub outputs: Vec<Output>,
    /// Parameter values used.
    pub params: Vec<(String, i64)>,
    /// The formulation.
    pub formulation: Formulation,
}

impl Program {
    /// Total number of scalar constraint rows.
    pub fn num_rows(&self) -> usize {
        self.instances.iter().map(|i| i.rows.len()).sum()
    }
}

/// Largest number of instances one family or case may have.
pub const MAX_INSTANCES: i64 = 10_000_000;

/// Largest number of instances a whole model may have: declared families, let cases and
/// constraint cases together (checked before anything is allocated from the parameters).
pub const MAX_TOTAL_INSTANCES: i64 = 50_000_000;

#[derive(Clone, Debug)]
enum Val {
    S(u32),
    P(u32, u32),
    Int(i64),
}

#[derive(Clone, Debug)]
enum LetState {
    InProgress,
    Done(Val),
    Failed,
}

struct FamilyInst {
    lo: i64,
    hi: i64,
    range_text: String,
    nodes: Vec<Val>,
}

struct Ex<'a> {
    m: &'a CheckedModel,
    inputs: &'a Inputs,
    check_only: bool,
    formulation: Formulation,
    params: HashMap<&'a str, i64>,
    g: Graph,
    vars: Vec<ProgVar>,
    fams: HashMap<&'a str, (usize, FamilyInst)>,
    lets: HashMap<&'a str, usize>,
    let_state: HashMap<(usize, i64), LetState>,
    let_domains: Vec<HashMap<i64, usize>>,
    let_order: Vec<Vec<i64>>,
    diags: Vec<Diagnostic>,
    instances: Vec<Instance>,
    families: Vec<ProgConstraintFamily>,
    def_family: HashMap<usize, usize>,
}

const NO_INDEX: i64 = i64::MIN;

fn param_text(params: &[(String, i64)]) -> String {
    params
        .iter()
        .map(|(k, v)| format!("{k} = {v}"))
        .collect::<Vec<_>>()
        .join(", ")
}

/// Expand a checked model. Diagnostics are returned, deduplicated, in source order.
pub fn expand(
    m: &CheckedModel,
    inputs: &Inputs,
    formulation: Formulation,
    check_only: bool,
) -> Result<Program, Vec<Diagnostic>> {
    let mut ex = Ex {
        m,
        inputs,
        check_only,
        formulation,
        params: HashMap::new(),
        g: Graph::default(),
        vars: Vec::new(),
        fams: HashMap::new(),
        lets: m
            .lets
            .iter()
            .enumerate()
            .map(|(i, l)| (l.name.as_str(), i))
            .collect(),
        let_state: HashMap::new(),
        let_domains: vec![HashMap::new(); m.lets.len()],
        let_order: vec![Vec::new(); m.lets.len()],
        diags: Vec::new(),
        instances: Vec::new(),
        families: Vec::new(),
        def_family: HashMap::new(),
    };
    let prog = ex.run();
    let mut diags = std::mem::take(&mut ex.diags);
    let mut seen = std::collections::HashSet::new();
    diags.retain(|d| seen.insert((d.code_str(), d.span(), d.message().to_string())));
    diags.sort_by_key(|d| d.span().offset);
    match prog {
        Some(p) if diags.is_empty() => Ok(p),
        _ => Err(diags),
    }
}

impl<'a> Ex<'a> {
    fn param_list(&self) -> Vec<(String, i64)> {
        self.m
            .params
            .iter()
            .filter_map(|p| {
                self.params
                    .get(p.name.name.as_str())
                    .map(|v| (p.name.name.clone(), *v))
            })
            .collect()
    }

    fn run(&mut self) -> Option<Program> {
        let m = self.m;
        for p in &m.params {
            match self.inputs.params.get(&p.name.name) {
                Some(&v) if v >= p.min => {
                    self.params.insert(p.name.name.as_str(), v);
                }
                Some(&v) => self.diags.push(
                    Diagnostic::new(
                        "olivar::lang::param",
                        format!(
                            "parameter `{}` = {v} is below its minimum {}",
                            p.name.name, p.min
                        ),
                        p.name.span,
                        format!("declared with minimum {}", p.min),
                    )
                    .with_help(format!("give {} >= {}", p.name.name, p.min)),
                ),
                None => self.diags.push(
                    Diagnostic::new(
                        "olivar::lang::param",
                        format!("parameter `{}` has no value", p.name.name),
                        p.name.span,
                        "needs a value",
                    )
                    .with_help(format!(
                        "give it in the data file's \"params\" (or `--param {}=...`)",
                        p.name.name
                    )),
                ),
            }
        }
        if !self.diags.is_empty() || !self.total_within_cap() {
            return None;
        }
        // Declared families: free ones last, so that their initial-value expressions can
        // read the others.
        let order: Vec<usize> = (0..m.families.len())
            .filter(|&i| m.families[i].role != Role::Free)
            .chain((0..m.families.len()).filter(|&i| m.families[i].role == Role::Free))
            .collect();
        // A family that cannot be declared (its diagnostic is recorded) is left out: its uses
        // evaluate to nothing, and the rest of the model is still expanded for more errors.
        for fi in order {
            self.declare_family(fi);
        }
        for (ci, c) in m.constraints.iter().enumerate() {
            let _ = ci;
            self.families.push(ProgConstraintFamily {
                name: c.name.clone(),
                definition: false,
                inequality: c.rel != Relation::Eq,
            });
        }
        // Let domains.
        for (li, l) in m.lets.iter().enumerate() {
            for (ki, case) in l.cases.iter().enumerate() {
                let Some(idxs) = self.case_indices(case) else {
                    continue;
                };
                for i in idxs {
                    if let Some(&prev) = self.let_domains[li].get(&i) {
                        let first = &l.cases[prev];
                        let d = Diagnostic::new(
                            "olivar::lang::duplicate",
                            format!(
                                "`{}` defines {} twice{}",
                                l.name,
                                show_index(&l.name, i),
                                self.with_params()
                            ),
                            case.name.span.join(pat_span(case)),
                            "defined again here",
                        )
                        .with_label(first.name.span.join(pat_span(first)), "first defined here")
                        .with_help("make the cases' index ranges disjoint");
                        self.diags.push(d);
                    } else {
                        self.let_domains[li].insert(i, ki);
                        self.let_order[li].push(i);
                    }
                }
            }
        }
        // Evaluate every let value, in order of declaration and increasing index, so that
        // recursions over decreasing indices stay shallow.
        for li in 0..m.lets.len() {
            let mut idx = self.let_order[li].clone();
            idx.sort_unstable();
            for i in idx {
                let span = m.lets[li].span;
                let _ = self.let_value(li, i, span);
            }
        }
        // Free initial-value expressions.
        let mut patched = false;
        for f in &m.families {
            if let (Some(init), Role::Free) = (&f.init, f.role) {
                if self.inputs.families.contains_key(&f.name.name) {
                    continue;
                }
                let Some(v) = self.eval(init, None) else {
                    continue;
                };
                let Some((_, fam)) = self.fams.get(f.name.name.as_str()) else {
                    continue;
                };
                let nodes = match &fam.nodes[0] {
                    Val::S(n) => vec![*n],
                    Val::P(a, b) => vec![*a, *b],
                    Val::Int(_) => vec![],
                };
                let vals: Vec<f64> = match v {
                    Val::S(n) => vec![self.g.node(n).val],
                    Val::P(a, b) => vec![self.g.node(a).val, self.g.node(b).val],
                    Val::Int(i) => vec![i as f64],
                };
                for (n, v) in nodes.into_iter().zip(vals) {
                    let vi = self.g.node(n).a as usize;
                    self.vars[vi].value = v;
                    self.g.set_var_value(n, v);
                }
                patched = true;
            }
        }
        if patched {
            let x: Vec<f64> = self.vars.iter().map(|v| v.value).collect();
            self.g.refresh(&x);
            for (vi, v) in self.vars.iter_mut().enumerate() {
                if v.role == VarRole::Lifted {
                    let n = self.g.var(vi as u32, 0.0);
                    v.value = self.g.node(n).val;
                }
            }
        }
        // Constraints.
        for (ci, c) in m.constraints.iter().enumerate() {
            let mut seen: HashMap<i64, usize> = HashMap::new();
            for (ki, case) in c.cases.iter().enumerate() {
                let Some(idxs) = self.case_indices(case) else {
                    continue;
                };
                let var = match &case.pat {
                    Some(IndexPat::Over { var, .. }) => Some(var.name.as_str()),
                    _ => None,
                };
                for i in idxs {
                    if let Some(&prev) = seen.get(&i) {
                        let first = &c.cases[prev];
                        self.diags.push(
                            Diagnostic::new(
                                "olivar::lang::duplicate",
                                format!(
                                    "constraint `{}` has two cases for {}{}",
                                    c.name,
                                    show_index(&c.name, i),
                                    self.with_params()
                                ),
                                case.name.span.join(pat_span(case)),
                                "second case",
                            )
                            .with_label(first.name.span.join(pat_span(first)), "first case")
                            .with_help("make the cases' index ranges disjoint"),
                        );
                        continue;
                    }
                    seen.insert(i, ki);
                    let env = var.map(|v| (v, i));
                    let Some(lhs) = case.lhs.as_ref() else {
                        continue;
                    };
                    let (Some(l), Some(r)) = (self.eval(lhs, env), self.eval(&case.rhs, env))
                    else {
                        continue;
                    };
                    // An inequality's row is `lhs - rhs <= 0`; `>=` swaps the sides.
                    let (l, r) = if case.rel == Relation::Ge {
                        (r, l)
                    } else {
                        (l, r)
                    };
                    let rows = match (l, r) {
                        (Val::P(a, b), Val::P(c2, d)) => {
                            vec![self.g.bin(Op::Sub, a, c2), self.g.bin(Op::Sub, b, d)]
                        }
                        (l, r) => {
                            let (Some(a), Some(b)) = (self.scalar(l), self.scalar(r)) else {
                                continue;
                            };
                            vec![self.g.bin(Op::Sub, a, b)]
                        }
                    };
                    self.instances.push(Instance {
                        family: ci,
                        index: (i != NO_INDEX).then_some(i),
                        rows,
                    });
                }
            }
        }
        if !self.diags.is_empty() {
            return None;
        }
        // Outputs.
        let mut outputs = Vec::new();
        for f in &m.families {
            let Some((_, fi)) = self.fams.get(f.name.name.as_str()) else {
                continue;
            };
            let entries = fi
                .nodes
                .iter()
                .enumerate()
                .map(|(k, v)| {
                    let idx = f.range.as_ref().map(|_| fi.lo + k as i64);
                    (idx, val_nodes(v))
                })
                .collect();
            outputs.push(Output {
                name: f.name.name.clone(),
                role: OutputRole::Declared(f.role),
                ty: match f.kind {
                    super::ast::Kind::Point => Ty::Point,
                    super::ast::Kind::Angle => Ty::Scalar(super::check::Dim::Angle),
                    super::ast::Kind::Length => Ty::Scalar(super::check::Dim::Length),
                    super::ast::Kind::Scalar => Ty::Scalar(super::check::Dim::Other),
                },
                indexed: f.range.is_some(),
                entries,
            });
        }
        for (li, l) in m.lets.iter().enumerate() {
            let mut idx = self.let_order[li].clone();
            idx.sort_unstable();
            let entries = idx
                .into_iter()
                .filter_map(|i| match self.let_state.get(&(li, i)) {
                    Some(LetState::Done(v)) => Some(((i != NO_INDEX).then_some(i), val_nodes(v))),
                    _ => None,
                })
                .collect();
            outputs.push(Output {
                name: l.name.clone(),
                role: OutputRole::Let,
                ty: l.ty,
                indexed: l.indexed,
                entries,
            });
        }
        Some(Program {
            graph: std::mem::take(&mut self.g),
            vars: std::mem::take(&mut self.vars),
            constraint_families: std::mem::take(&mut self.families),
            instances: std::mem::take(&mut self.instances),
            outputs,
            params: self.param_list(),
            formulation: self.formulation,
        })
    }

    fn with_params(&self) -> String {
        let p = self.param_list();
        if p.is_empty() {
            String::new()
        } else {
            format!(" (with {})", param_text(&p))
        }
    }

    /// Evaluate a parameter-only integer expression.
    fn int(&mut self, e: &Expr, env: Option<(&str, i64)>) -> Option<i64> {
        let overflow = |s: &mut Self| {
            let d = Diagnostic::new(
                "olivar::lang::index",
                format!(
                    "index arithmetic overflows 64-bit integers{}",
                    s.with_params()
                ),
                e.span,
                "too large",
            )
            .with_help("use smaller parameter values or literals (at most 10^15)");
            s.diags.push(d);
            None
        };
        match &e.kind {
            ExprKind::Num { value, .. } => {
                if value.abs() > 1e15 {
                    return overflow(self);
                }
                Some(*value as i64)
            }
            ExprKind::Name(id) => {
                if let Some((v, i)) = env
                    && v == id.name
                {
                    return Some(i);
                }
                self.params.get(id.name.as_str()).copied()
            }
            ExprKind::Neg(a) => self.int(a, env)?.checked_neg().or_else(|| overflow(self)),
            ExprKind::Bin(op, a, b) => {
                let (x, y) = (self.int(a, env)?, self.int(b, env)?);
                let r = match op {
                    BinOp::Add => x.checked_add(y),
                    BinOp::Sub => x.checked_sub(y),
                    _ => x.checked_mul(y),
                };
                r.or_else(|| overflow(self))
            }
            _ => None,
        }
    }

    fn range_bounds(&mut self, r: &Range) -> Option<(i64, i64)> {
        let lo = self.int(&r.lo, None)?;
        let hi = self.int(&r.hi, None)?;
        let hi = if r.inclusive {
            hi
        } else if let Some(h) = hi.checked_sub(1) {
            h
        } else {
            self.diags.push(
                Diagnostic::new(
                    "olivar::lang::index",
                    format!(
                        "index range ends below the smallest integer{}",
                        self.with_params()
                    ),
                    r.span,
                    "overflows",
                )
                .with_help("use smaller parameter values or an inclusive range `..=`"),
            );
            return None;
        };
        if hi.saturating_sub(lo) >= MAX_INSTANCES {
            self.diags.push(
                Diagnostic::new(
                    "olivar::lang::index",
                    format!("index range {lo}..={hi} is too large{}", self.with_params()),
                    r.span,
                    "too many instances",
                )
                .with_help(format!("at most {MAX_INSTANCES} instances per family")),
            );
            return None;
        }
        Some((lo, hi))
    }

    /// Count every instance the model would have (declared families, let cases, constraint
    /// cases) from the index ranges alone, and refuse more than [`MAX_TOTAL_INSTANCES`] before
    /// anything is allocated. A range that cannot be evaluated counts as empty here (its own
    /// diagnostic comes when it is expanded).
    fn total_within_cap(&mut self) -> bool {
        let m = self.m;
        let mut parts: Vec<(i64, Span)> = Vec::new();
        for f in &m.families {
            let n = match &f.range {
                None => 1,
                Some(r) => self.range_bounds(r).map_or(0, |(lo, hi)| count(lo, hi)),
            };
            parts.push((n, f.name.span));
        }
        let cases = m
            .lets
            .iter()
            .flat_map(|l| &l.cases)
            .chain(m.constraints.iter().flat_map(|c| &c.cases));
        for case in cases {
            let n = match &case.pat {
                Some(IndexPat::Over { range, .. }) => {
                    self.range_bounds(range).map_or(0, |(lo, hi)| count(lo, hi))
                }
                _ => 1,
            };
            parts.push((n, case.name.span.join(pat_span(case))));
        }
        // Each part is below MAX_INSTANCES, so the sum of any realistic number of parts fits.
        let total: i128 = parts.iter().map(|&(n, _)| i128::from(n)).sum();
        if total <= i128::from(MAX_TOTAL_INSTANCES) {
            return true;
        }
        let Some(&(largest, span)) = parts.iter().max_by_key(|p| p.0) else {
            return true;
        };
        self.diags.push(
            Diagnostic::new(
                "olivar::lang::size",
                format!(
                    "the model would have {total} instances in all{}, more than the {MAX_TOTAL_INSTANCES} a model may have",
                    self.with_params()
                ),
                span,
                format!("the largest part: {largest} instances"),
            )
            .with_help(format!(
                "use smaller parameter values or split the problem (at most {MAX_INSTANCES} instances per family and {MAX_TOTAL_INSTANCES} in all, families, let cases and constraint cases together)"
            )),
        );
        false
    }

    fn case_indices(&mut self, case: &Case) -> Option<Vec<i64>> {
        match &case.pat {
            None => Some(vec![NO_INDEX]),
            Some(IndexPat::At(e)) => Some(vec![self.int(e, None)?]),
            Some(IndexPat::Over { range, .. }) => {
                let (lo, hi) = self.range_bounds(range)?;
                Some((lo..=hi).collect())
            }
        }
    }

    fn declare_family(&mut self, fi: usize) {
        let f = &self.m.families[fi];
        let name = f.name.name.as_str();
        let (lo, hi, range_text) = match &f.range {
            None => (0, 0, String::new()),
            Some(r) => match self.range_bounds(r) {
                Some((lo, hi)) => {
                    let src = &self.m.source.text;
                    let text = src
                        .get(r.span.offset..r.span.offset + r.span.len)
                        .unwrap_or("")
                        .to_string();
                    (lo, hi, text)
                }
                None => return,
            },
        };
        let count = if hi >= lo { (hi - lo + 1) as usize } else { 0 };
        let bounds = match f.bounds.clone() {
            None => None,
            Some(b) => match self.family_bounds(name, &b) {
                Some(b) => Some(b),
                None => return,
            },
        };
        let f = &self.m.families[fi];
        let rows = if f.kind == super::ast::Kind::Point {
            2
        } else {
            1
        };
        let data = self.inputs.families.get(name);
        if data.is_none() && !self.check_only && f.role != Role::Free {
            self.diags.push(
                Diagnostic::new(
                    "olivar::lang::data-missing",
                    format!(
                        "the data file has no values for {} `{name}`",
                        f.role.keyword()
                    ),
                    f.name.span,
                    "declared here",
                )
                .with_help(format!(
                    "add \"{name}\" to the data file's \"{}\" section",
                    f.role.keyword()
                )),
            );
            return;
        }
        let mut nodes = Vec::with_capacity(count);
        for k in 0..count {
            let idx = lo + k as i64;
            let mut comps = [0u32; 2];
            for (c, comp) in comps.iter_mut().enumerate().take(rows) {
                let flat = k * rows + c;
                let value = data.and_then(|d| d.values.get(flat).copied());
                let value = value.unwrap_or(if f.role == Role::Free { 0.0 } else { 1.0 });
                let variance = data
                    .and_then(|d| d.variances.get(flat).copied())
                    .unwrap_or(1.0);
                let vname = format!(
                    "{name}{}{}",
                    if f.range.is_some() {
                        format!("[{idx}]")
                    } else {
                        String::new()
                    },
                    if rows == 2 {
                        if c == 0 { ".x" } else { ".y" }
                    } else {
                        ""
                    }
                );
                *comp = match f.role {
                    Role::Measured | Role::Free => {
                        let vi = self.vars.len() as u32;
                        self.vars.push(ProgVar {
                            name: vname,
                            role: if f.role == Role::Measured {
                                VarRole::Measured
                            } else {
                                VarRole::Free
                            },
                            value,
                            variance: if f.role == Role::Measured {
                                variance
                            } else {
                                0.0
                            },
                            bounds,
                        });
                        self.g.var(vi, value)
                    }
                    Role::Fixed | Role::Data => self.g.konst(value),
                };
            }
            nodes.push(if rows == 2 {
                Val::P(comps[0], comps[1])
            } else {
                Val::S(comps[0])
            });
        }
        self.fams.insert(
            name,
            (
                fi,
                FamilyInst {
                    lo,
                    hi,
                    range_text,
                    nodes,
                },
            ),
        );
    }

    /// The values of a family's `in [lower, upper]`: constants (numbers, parameters, fixed
    /// and data values), not NaN, `lower <= upper`; otherwise a diagnostic and `None`.
    fn family_bounds(&mut self, name: &str, (lower, upper): &(Expr, Expr)) -> Option<(f64, f64)> {
        let mut vals = [0.0; 2];
        for (v, e) in vals.iter_mut().zip([lower, upper]) {
            let value = match self.eval(e, None)? {
                Val::Int(i) => i as f64,
                Val::S(n) if self.g.is_const(n) => self.g.node(n).c,
                _ => {
                    self.diags.push(
                        Diagnostic::new(
                            "olivar::lang::bounds",
                            format!("a bound of `{name}` is not a constant"),
                            e.span,
                            "reads a measured or free quantity",
                        )
                        .with_help("bounds are numbers, parameters, fixed or data values; write an inequality constraint for anything else"),
                    );
                    return None;
                }
            };
            if value.is_nan() {
                self.diags.push(
                    Diagnostic::new(
                        "olivar::lang::bounds",
                        format!("a bound of `{name}` is NaN{}", self.with_params()),
                        e.span,
                        "NaN",
                    )
                    .with_help("check the data values the bound reads"),
                );
                return None;
            }
            *v = value;
        }
        if vals[0] > vals[1] {
            self.diags.push(
                Diagnostic::new(
                    "olivar::lang::bounds",
                    format!(
                        "the bounds of `{name}` are empty: lower {} > upper {}{}",
                        vals[0],
                        vals[1],
                        self.with_params()
                    ),
                    lower.span.join(upper.span),
                    "lower > upper",
                )
                .with_help("write the smaller bound first: `in [lower, upper]`"),
            );
            return None;
        }
        Some((vals[0], vals[1]))
    }

    fn scalar(&mut self, v: Val) -> Option<u32> {
        match v {
            Val::S(n) => Some(n),
            Val::Int(i) => Some(self.g.konst(i as f64)),
            Val::P(..) => None,
        }
    }

    fn circular(&mut self, li: usize, idx: i64, use_span: Span) {
        let l = &self.m.lets[li];
        let d = Diagnostic::new(
            "olivar::lang::circular",
            format!(
                "circular definition: {} depends on itself{}",
                show_index(&l.name, idx),
                self.with_params()
            ),
            use_span,
            "used here while being defined",
        )
        .with_label(l.span, "defined here")
        .with_help("a let may only use earlier indices of itself, e.g. p[n-1] in p[n]");
        self.diags.push(d);
        self.let_state.insert((li, idx), LetState::Failed);
    }

    /// The value of `li[idx]`, evaluating it (and whatever it needs) first if need be.
    fn let_value(&mut self, li: usize, idx: i64, use_span: Span) -> Option<Val> {
        match self.let_state.get(&(li, idx)) {
            Some(LetState::Done(v)) => return Some(v.clone()),
            Some(LetState::Failed) => return None,
            Some(LetState::InProgress) => {
                self.circular(li, idx, use_span);
                return None;
            }
            None => {}
        }
        if !self.let_domains[li].contains_key(&idx) {
            let l = &self.m.lets[li];
            let covered = describe_domain(&self.let_order[li]);
            self.diags.push(
                Diagnostic::new(
                    "olivar::lang::index",
                    format!(
                        "{} is not defined{}",
                        show_index(&l.name, idx),
                        self.with_params()
                    ),
                    use_span,
                    format!("`{}` is defined for {covered}", l.name),
                )
                .with_label(l.span, "defined here")
                .with_help("add a case for this index, or use an index inside the let's cases"),
            );
            return None;
        }
        self.force(li, idx);
        match self.let_state.get(&(li, idx)) {
            Some(LetState::Done(v)) => Some(v.clone()),
            _ => None,
        }
    }

    /// Evaluate `li[idx]` and every let value it depends on, depth first with an explicit
    /// work stack (no recursion, so chains of any length work: `s[n] = s[n+1] + x[n]` for
    /// N = 10^5 is a 10^5-deep dependency chain). A dependency on a value still being
    /// evaluated, i.e. one on the current path, is a real cycle.
    fn force(&mut self, li: usize, idx: i64) {
        // (let, index, dependencies already pushed)
        let mut stack: Vec<(usize, i64, bool)> = vec![(li, idx, false)];
        while let Some(&(l, i, expanded)) = stack.last() {
            match self.let_state.get(&(l, i)) {
                Some(LetState::Done(_) | LetState::Failed) => {
                    stack.pop();
                    continue;
                }
                // Only the expanded entry of a value is ever in progress at the top.
                Some(LetState::InProgress) if !expanded => {
                    stack.pop();
                    continue;
                }
                _ => {}
            }
            if expanded {
                stack.pop();
                self.evaluate_let(l, i);
                continue;
            }
            if let Some(top) = stack.last_mut() {
                top.2 = true;
            }
            self.let_state.insert((l, i), LetState::InProgress);
            let deps = self.let_deps(l, i);
            // Reversed, so that dependencies are evaluated in the order they are written.
            for (l2, i2, span) in deps.into_iter().rev() {
                match self.let_state.get(&(l2, i2)) {
                    Some(LetState::InProgress) => self.circular(l2, i2, span),
                    Some(_) => {}
                    None => {
                        // An index outside the let's cases is reported when the value is
                        // evaluated.
                        if self.let_domains[l2].contains_key(&i2) {
                            stack.push((l2, i2, false));
                        }
                    }
                }
            }
        }
    }

    /// Evaluate one let value whose dependencies are all evaluated (or failed).
    fn evaluate_let(&mut self, li: usize, idx: i64) {
        let l = &self.m.lets[li];
        let Some(&ki) = self.let_domains[li].get(&idx) else {
            self.let_state.insert((li, idx), LetState::Failed);
            return;
        };
        let case = &l.cases[ki];
        let env = match &case.pat {
            Some(IndexPat::Over { var, .. }) => Some((var.name.as_str(), idx)),
            _ => None,
        };
        let v = self.eval(&case.rhs, env);
        if matches!(self.let_state.get(&(li, idx)), Some(LetState::Failed)) {
            return;
        }
        let Some(v) = v else {
            self.let_state.insert((li, idx), LetState::Failed);
            return;
        };
        let v = if self.formulation == Formulation::Lifted {
            self.lift(li, idx, v)
        } else {
            v
        };
        self.let_state.insert((li, idx), LetState::Done(v));
    }

    /// The let values that `li[idx]`'s definition reads, with the span of each use (names
    /// resolve as in [`Ex::eval`]).
    fn let_deps(&mut self, li: usize, idx: i64) -> Vec<(usize, i64, Span)> {
        let l = &self.m.lets[li];
        let Some(&ki) = self.let_domains[li].get(&idx) else {
            return Vec::new();
        };
        let case = &l.cases[ki];
        let env = match &case.pat {
            Some(IndexPat::Over { var, .. }) => Some((var.name.as_str(), idx)),
            _ => None,
        };
        let mut out = Vec::new();
        self.collect_deps(&case.rhs, env, &mut out);
        out
    }

    fn collect_deps(
        &mut self,
        e: &Expr,
        env: Option<(&str, i64)>,
        out: &mut Vec<(usize, i64, Span)>,
    ) {
        match &e.kind {
            ExprKind::Num { .. } => {}
            ExprKind::Name(id) => {
                if env.is_some_and(|(v, _)| v == id.name)
                    || self.params.contains_key(id.name.as_str())
                    || self.fams.contains_key(id.name.as_str())
                {
                    return;
                }
                if let Some(&l2) = self.lets.get(id.name.as_str()) {
                    out.push((l2, NO_INDEX, id.span));
                }
            }
            ExprKind::Index(id, idx) => {
                if self.fams.contains_key(id.name.as_str()) {
                    return;
                }
                let Some(&l2) = self.lets.get(id.name.as_str()) else {
                    return;
                };
                if let Some(i) = self.int(idx, env) {
                    out.push((l2, i, e.span));
                }
            }
            ExprKind::Tuple(a, b) | ExprKind::Bin(_, a, b) => {
                self.collect_deps(a, env, out);
                self.collect_deps(b, env, out);
            }
            ExprKind::Neg(a) | ExprKind::Component(a, _) => self.collect_deps(a, env, out),
            ExprKind::Call(_, args) => {
                for a in args {
                    self.collect_deps(a, env, out);
                }
            }
        }
    }

    fn lift(&mut self, li: usize, idx: i64, v: Val) -> Val {
        let name = &self.m.lets[li].name;
        let base = if idx == NO_INDEX {
            name.clone()
        } else {
            format!("{name}[{idx}]")
        };
        let comps: Vec<(u32, &str)> = match v {
            Val::S(n) => vec![(n, "")],
            Val::P(a, b) => vec![(a, ".x"), (b, ".y")],
            Val::Int(i) => return Val::Int(i),
        };
        let fam = match self.def_family.get(&li) {
            Some(&f) => f,
            None => {
                let f = self.families.len();
                self.families.push(ProgConstraintFamily {
                    name: name.clone(),
                    definition: true,
                    inequality: false,
                });
                self.def_family.insert(li, f);
                f
            }
        };
        let mut out = Vec::new();
        let mut rows = Vec::new();
        for (n, suffix) in comps {
            if self.g.is_const(n) {
                out.push(n);
                continue;
            }
            let vi = self.vars.len() as u32;
            let init = self.g.node(n).val;
            self.vars.push(ProgVar {
                name: format!("{base}{suffix}"),
                role: VarRole::Lifted,
                value: init,
                variance: 0.0,
                bounds: None,
            });
            let var = self.g.var(vi, init);
            self.g.define(vi, n);
            rows.push(self.g.bin(Op::Sub, var, n));
            out.push(var);
        }
        if !rows.is_empty() {
            self.instances.push(Instance {
                family: fam,
                index: (idx != NO_INDEX).then_some(idx),
                rows,
            });
        }
        if out.len() == 2 {
            Val::P(out[0], out[1])
        } else {
            Val::S(out[0])
        }
    }

    fn family_value(&mut self, name: &str, idx: Option<(i64, Span)>) -> Option<Val> {
        let (fi, inst) = self.fams.get(name)?;
        let (fi, lo, hi) = (*fi, inst.lo, inst.hi);
        match idx {
            None => inst.nodes.first().cloned(),
            Some((i, span)) => {
                if i < lo || i > hi {
                    let f = &self.m.families[fi];
                    let text = inst.range_text.clone();
                    let concrete = if text.trim() == format!("{lo}..={hi}") {
                        String::new()
                    } else {
                        let p = param_text(&self.param_list());
                        if p.is_empty() {
                            format!(" (= {lo}..={hi})")
                        } else {
                            format!(" (= {lo}..={hi} with {p})")
                        }
                    };
                    let mut d = Diagnostic::new(
                        "olivar::lang::index",
                        format!(
                            "index {i} is outside the declared range of `{name}`, {text}{concrete}"
                        ),
                        span,
                        format!("{name}[{i}] does not exist"),
                    )
                    .with_help(format!("`{name}` exists for indices {lo} to {hi}"));
                    if let Some(r) = &f.range {
                        d = d.with_label(r.span, "declared range");
                    }
                    self.diags.push(d);
                    return None;
                }
                inst.nodes.get((i - lo) as usize).cloned()
            }
        }
    }

    fn eval(&mut self, e: &Expr, env: Option<(&str, i64)>) -> Option<Val> {
        match &e.kind {
            ExprKind::Num { value, unit, .. } => {
                Some(Val::S(self.g.konst(value * unit_factor(*unit))))
            }
            ExprKind::Name(id) => {
                if let Some((v, i)) = env
                    && v == id.name
                {
                    return Some(Val::Int(i));
                }
                if let Some(&p) = self.params.get(id.name.as_str()) {
                    return Some(Val::Int(p));
                }
                if self.fams.contains_key(id.name.as_str()) {
                    return self.family_value(&id.name, None);
                }
                if let Some(&li) = self.lets.get(id.name.as_str()) {
                    return self.let_value(li, NO_INDEX, id.span);
                }
                if id.name == "pi" {
                    return Some(Val::S(self.g.konst(std::f64::consts::PI)));
                }
                None
            }
            ExprKind::Index(id, idx) => {
                let i = self.int(idx, env)?;
                if self.fams.contains_key(id.name.as_str()) {
                    return self.family_value(&id.name, Some((i, idx.span)));
                }
                let li = *self.lets.get(id.name.as_str())?;
                self.let_value(li, i, e.span)
            }
            ExprKind::Tuple(a, b) => {
                let x = self.eval(a, env)?;
                let y = self.eval(b, env)?;
                Some(Val::P(self.scalar(x)?, self.scalar(y)?))
            }
            ExprKind::Neg(a) => match self.eval(a, env)? {
                Val::S(n) => Some(Val::S(self.g.un(Op::Neg, n))),
                Val::P(x, y) => Some(Val::P(self.g.un(Op::Neg, x), self.g.un(Op::Neg, y))),
                Val::Int(i) => Some(Val::Int(i.checked_neg()?)),
            },
            ExprKind::Component(a, c) => match self.eval(a, env)? {
                Val::P(x, y) => Some(Val::S(if *c == 0 { x } else { y })),
                _ => None,
            },
            ExprKind::Bin(op, a, b) => {
                let x = self.eval(a, env)?;
                let y = self.eval(b, env)?;
                let gop = match op {
                    BinOp::Add => Op::Add,
                    BinOp::Sub => Op::Sub,
                    BinOp::Mul => Op::Mul,
                    BinOp::Div => Op::Div,
                };
                match (x, y) {
                    (Val::P(a1, a2), Val::P(b1, b2)) => {
                        Some(Val::P(self.g.bin(gop, a1, b1), self.g.bin(gop, a2, b2)))
                    }
                    (Val::P(a1, a2), s) => {
                        let s = self.scalar(s)?;
                        Some(Val::P(self.g.bin(gop, a1, s), self.g.bin(gop, a2, s)))
                    }
                    (s, Val::P(b1, b2)) => {
                        let s = self.scalar(s)?;
                        Some(Val::P(self.g.bin(gop, s, b1), self.g.bin(gop, s, b2)))
                    }
                    (x, y) => {
                        let (x, y) = (self.scalar(x)?, self.scalar(y)?);
                        Some(Val::S(self.g.bin(gop, x, y)))
                    }
                }
            }
            ExprKind::Call(f, args) => {
                if !FUNCTIONS.iter().any(|x| x.0 == f.name) {
                    return None;
                }
                let mut vals = Vec::with_capacity(args.len());
                for a in args {
                    vals.push(self.eval(a, env)?);
                }
                self.call(&f.name, vals)
            }
        }
    }

    fn call(&mut self, name: &str, vals: Vec<Val>) -> Option<Val> {
        let g = &mut self.g;
        let s = |v: &Val, g: &mut Graph| match v {
            Val::S(n) => Some(*n),
            Val::Int(i) => Some(g.konst(*i as f64)),
            Val::P(..) => None,
        };
        let p = |v: &Val| match v {
            Val::P(a, b) => Some((*a, *b)),
            _ => None,
        };
        Some(match (name, vals.as_slice()) {
            ("sin", [a]) => {
                let a = s(a, g)?;
                Val::S(g.un(Op::Sin, a))
            }
            ("cos", [a]) => {
                let a = s(a, g)?;
                Val::S(g.un(Op::Cos, a))
            }
            ("tan", [a]) => {
                let a = s(a, g)?;
                Val::S(g.un(Op::Tan, a))
            }
            ("sqrt", [a]) => {
                let a = s(a, g)?;
                Val::S(g.un(Op::Sqrt, a))
            }
            ("wrap", [a]) => {
                let a = s(a, g)?;
                Val::S(g.un(Op::Wrap, a))
            }
            ("atan2", [a, b]) => {
                let (a, b) = (s(a, g)?, s(b, g)?);
                Val::S(g.bin(Op::Atan2, a, b))
            }
            ("hypot", [a, b]) => {
                let (a, b) = (s(a, g)?, s(b, g)?);
                Val::S(g.bin(Op::Hypot, a, b))
            }
            ("dir", [a]) => {
                let a = s(a, g)?;
                Val::P(g.un(Op::Cos, a), g.un(Op::Sin, a))
            }
            ("rot", [a, v]) => {
                let a = s(a, g)?;
                let (x, y) = p(v)?;
                let (c, sn) = (g.un(Op::Cos, a), g.un(Op::Sin, a));
                let (cx, sy) = (g.bin(Op::Mul, c, x), g.bin(Op::Mul, sn, y));
                let (sx, cy) = (g.bin(Op::Mul, sn, x), g.bin(Op::Mul, c, y));
                Val::P(g.bin(Op::Sub, cx, sy), g.bin(Op::Add, sx, cy))
            }
            ("dot", [u, v]) => {
                let ((a, b), (c, d)) = (p(u)?, p(v)?);
                let (ac, bd) = (g.bin(Op::Mul, a, c), g.bin(Op::Mul, b, d));
                Val::S(g.bin(Op::Add, ac, bd))
            }
            ("cross", [u, v]) => {
                let ((a, b), (c, d)) = (p(u)?, p(v)?);
                let (ad, bc) = (g.bin(Op::Mul, a, d), g.bin(Op::Mul, b, c));
                Val::S(g.bin(Op::Sub, ad, bc))
            }
            ("norm", [u]) => {
                let (a, b) = p(u)?;
                Val::S(g.bin(Op::Hypot, a, b))
            }
            _ => return None,
        })
    }
}

fn val_nodes(v: &Val) -> Vec<u32> {
    match v {
        Val::S(n) => vec![*n],
        Val::P(a, b) => vec![*a, *b],
        Val::Int(_) => vec![],
    }
}

fn show_index(name: &str, i: i64) -> String {
    if i == NO_INDEX {
        format!("`{name}`")
    } else {
        format!("`{name}[{i}]`")
    }
}

/// Number of indices in `lo..=hi` (0 when empty); `hi - lo` is below [`MAX_INSTANCES`].
fn count(lo: i64, hi: i64) -> i64 {
    if hi >= lo { hi - lo + 1 } else { 0 }
}

fn pat_span(c: &Case) -> Span {
    match &c.pat {
        None => c.name.span,
        Some(IndexPat::At(e)) => e.span,
        Some(IndexPat::Over { range, .. }) => range.span,
    }
}

fn describe_domain(idx: &[i64]) -> String {
    let mut v: Vec<i64> = idx.iter().copied().filter(|&i| i != NO_INDEX).collect();
    v.sort_unstable();
    if v.is_empty() {
        return "no index".into();
    }
    let contiguous = v.windows(2).all(|w| w[1] == w[0] + 1);
    if contiguous {
        format!("indices {}..={}", v[0], v[v.len() - 1])
    } else {
        format!("{} indices from {} to {}", v.len(), v[0], v[v.len() - 1])
    }
}
