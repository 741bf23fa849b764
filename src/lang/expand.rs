//! Expansion of a checked model for concrete parameter values into a scalar expression graph:
//! one variable per measured or free scalar (and, in the lifted formulation, per let value),
//! and one list of residual nodes per constraint instance. Index-range errors, undefined let
//! indices, circular lets and duplicate cases are found here.

use std::collections::HashMap;

use super::ast::Kind;
use super::ast::{BinOp, Case, Expr, ExprKind, FamilyDecl, IndexPat, Range, Relation, Role};
use super::check::{CheckedModel, FUNCTIONS, Ty, int_like, unit_factor};
use super::diag::{Diagnostic, Span};
use super::graph::{Graph, Op};

mod plan;
mod stamp;
pub use plan::{
    FamilyDims, MAX_PLAN_INSTANCES, Plan, PlanCase, PlanFamily, PlanInput, expand_plan,
    family_dims, instance_count,
};
pub use stamp::expand_stamped;

/// How `let` values enter the problem; serialised `inline` or `lifted`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize)]
#[serde(rename_all = "snake_case")]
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
    /// Free families the data file holds fixed, every member at its value in `families`
    /// (e.g. the gauge unknown `theta0` of a corridor whose base heading is known).
    pub held: Vec<String>,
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
    /// A known value read by a [`StampedCase`] (a fixed or data member, or a held member of
    /// a free family): the engine holds it fixed. The general expansion folds such values
    /// into constants instead.
    Fixed,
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
pub struct ConstraintInstance {
    /// Index into [`Program::constraint_families`].
    pub family: usize,
    /// Index value (one entry per dimension), if the family is indexed.
    pub index: Option<Vec<i64>>,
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
    /// Instances (index: one entry per dimension).
    pub entries: Vec<(Option<Vec<i64>>, Vec<u32>)>,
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
    pub instances: Vec<ConstraintInstance>,
    /// Families and lets for reporting.
    pub outputs: Vec<Output>,
    /// Parameter values used.
    pub params: Vec<(String, i64)>,
    /// The formulation.
    pub formulation: Formulation,
    /// Constraint cases compiled once and stamped over their index ranges (see
    /// [`expand_stamped`]); empty from [`expand`]. Their instances come after
    /// [`Program::instances`] in [`Program::instance_index`]'s numbering.
    pub stamped: Vec<StampedCase>,
}

/// One constraint case compiled once: its residual rows over `inputs` input variables (graph
/// `Var` node `a` is the input's position), and per instance the program variable of each
/// input. ConstraintInstance `k` has the `k`-th index of `dims` in row-major order.
#[derive(Debug, Clone)]
pub struct StampedCase {
    /// Index into [`Program::constraint_families`].
    pub family: usize,
    /// Per index dimension: first and last index (equal for a fixed index like `[j, 1]`).
    pub dims: Vec<(i64, i64)>,
    /// The residual expressions (variables are the inputs).
    pub graph: Graph,
    /// Residual node ids (1 or 2).
    pub rows: Vec<u32>,
    /// Inputs per instance.
    pub inputs: usize,
    /// Program variable of every input of every instance (instance-major).
    pub vars: Vec<u32>,
}

impl StampedCase {
    /// Number of instances.
    pub fn len(&self) -> usize {
        self.dims.iter().map(|&(lo, hi)| dim_len(lo, hi)).product()
    }

    /// Whether the case has no instance.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// The index of instance `k`.
    pub fn index(&self, k: usize) -> Vec<i64> {
        unflatten(&self.dims, k)
    }
}

impl Program {
    /// Total number of scalar constraint rows.
    pub fn num_rows(&self) -> usize {
        self.instances.iter().map(|i| i.rows.len()).sum::<usize>()
            + self
                .stamped
                .iter()
                .map(|c| c.len() * c.rows.len())
                .sum::<usize>()
    }

    /// The index of constraint instance `k`: [`Program::instances`] first, then every
    /// stamped case's instances in order. `None` for an unindexed or unknown instance.
    pub fn instance_index(&self, k: usize) -> Option<Vec<i64>> {
        if let Some(i) = self.instances.get(k) {
            return i.index.clone();
        }
        let mut k = k - self.instances.len();
        for c in &self.stamped {
            let n = c.len();
            if k < n {
                return (!c.dims.is_empty()).then(|| c.index(k));
            }
            k -= n;
        }
        None
    }
}

/// Largest number of instances one family or case may have.
pub const MAX_INSTANCES: i64 = 10_000_000;

/// Largest number of instances a whole model may have: declared families, let cases and
/// constraint cases together (checked before anything is allocated from the parameters).
pub const MAX_TOTAL_INSTANCES: i64 = 50_000_000;

/// Bindings of an expression: the case's index variables and a function's parameters.
#[derive(Clone, Debug, Default)]
struct Env<'e> {
    ints: Vec<(&'e str, i64)>,
    vals: Vec<(&'e str, Val)>,
}

impl Env<'_> {
    fn int(&self, name: &str) -> Option<i64> {
        self.ints.iter().find(|v| v.0 == name).map(|v| v.1)
    }

    fn val(&self, name: &str) -> Option<&Val> {
        self.vals.iter().find(|v| v.0 == name).map(|v| &v.1)
    }
}

/// Deepest nesting of user-function calls (the checker rejects recursion; this guards the
/// expansion of a model whose recursion was reported).
const MAX_CALL_DEPTH: usize = 64;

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
    /// Per dimension: first and last index.
    dims: Vec<(i64, i64)>,
    /// Per dimension: the range as written.
    range_texts: Vec<String>,
    /// Row-major over the dimensions (empty when planning, see `plan.rs`).
    nodes: Vec<Val>,
    /// When planning: the shape of every member (`S` or `P`), standing for each of them
    /// while a case is compiled.
    template: Option<Val>,
    /// When planning: the members held fixed (sorted, flat), for a free family.
    held: Vec<usize>,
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
    let_state: HashMap<(usize, Vec<i64>), LetState>,
    let_domains: Vec<HashMap<Vec<i64>, usize>>,
    let_order: Vec<Vec<Vec<i64>>>,
    call_depth: usize,
    diags: Vec<Diagnostic>,
    instances: Vec<ConstraintInstance>,
    families: Vec<ProgConstraintFamily>,
    def_family: HashMap<usize, usize>,
    /// While a stamped case's first instance is evaluated: family members read as inputs.
    stamping: Option<Stamping>,
    /// Planning (see `plan.rs`): families are declared by their shape only (no member
    /// nodes, no variables) and the instance cap is [`MAX_PLAN_INSTANCES`].
    lean: bool,
}

/// The inputs of a case being compiled for stamping (see `stamp.rs`).
#[derive(Default)]
struct Stamping {
    /// (family, member) -> its input node(s) in the case's graph.
    slots: HashMap<(usize, usize), Val>,
    /// Per input: family, member and component.
    inputs: Vec<(usize, usize, usize)>,
}

/// A family's ranges: per dimension, its bounds `(lo, hi)`, and the ranges' source texts.
type FamilyRanges = (Vec<(i64, i64)>, Vec<String>);

/// The diagnostic for family `f` without values in the data file.
fn missing_data(f: &FamilyDecl) -> Diagnostic {
    let name = &f.name.name;
    if f.role == Role::Free {
        Diagnostic::new(
            "olivar::lang::data-missing",
            format!(
                "the data file has no values for free `{name}`, whose members the model holds fixed"
            ),
            f.name.span,
            "declared here",
        )
        .with_help(format!(
            "add \"{name}\" to the data file's \"free\" section: held members keep those values"
        ))
    } else {
        let role = f.role.keyword();
        Diagnostic::new(
            "olivar::lang::data-missing",
            format!("the data file has no values for {role} `{name}`"),
            f.name.span,
            "declared here",
        )
        .with_help(format!(
            "add \"{name}\" to the data file's \"{role}\" section"
        ))
    }
}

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
    let mut ex = Ex::new(m, inputs, formulation, check_only);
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
    fn new(
        m: &'a CheckedModel,
        inputs: &'a Inputs,
        formulation: Formulation,
        check_only: bool,
    ) -> Self {
        Ex {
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
            call_depth: 0,
            stamping: None,
            lean: false,
        }
    }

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

    /// Parameters, families, let values and free initial values: everything before the
    /// constraints. False when a parameter is missing or below its minimum.
    fn prepare(&mut self) -> bool {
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
            return false;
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
                for (i, _) in idxs {
                    if let Some(&prev) = self.let_domains[li].get(&i) {
                        let first = &l.cases[prev];
                        let d = Diagnostic::new(
                            "olivar::lang::duplicate",
                            format!(
                                "`{}` defines {} twice{}",
                                l.name,
                                show_index(&l.name, &i),
                                self.with_params()
                            ),
                            case.name.span.join(pat_span(case)),
                            "defined again here",
                        )
                        .with_label(first.name.span.join(pat_span(first)), "first defined here")
                        .with_help("make the cases' index ranges disjoint");
                        self.diags.push(d);
                    } else {
                        self.let_domains[li].insert(i.clone(), ki);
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
                let _ = self.let_value(li, &i, span);
            }
        }
        // Free initial-value expressions.
        let mut patched = false;
        for f in &m.families {
            if let (Some(init), Role::Free) = (&f.init, f.role) {
                if self.inputs.families.contains_key(&f.name.name) {
                    continue;
                }
                let Some(v) = self.eval(init, &Env::default()) else {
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
        true
    }

    fn run(&mut self) -> Option<Program> {
        if !self.prepare() {
            return None;
        }
        let m = self.m;
        // Constraints.
        for (ci, c) in m.constraints.iter().enumerate() {
            let mut seen: HashMap<Vec<i64>, usize> = HashMap::new();
            for (ki, case) in c.cases.iter().enumerate() {
                let Some(idxs) = self.case_indices(case) else {
                    continue;
                };
                for (i, env) in idxs {
                    if let Some(&prev) = seen.get(&i) {
                        let first = &c.cases[prev];
                        self.diags.push(
                            Diagnostic::new(
                                "olivar::lang::duplicate",
                                format!(
                                    "constraint `{}` has two cases for {}{}",
                                    c.name,
                                    show_index(&c.name, &i),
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
                    seen.insert(i.clone(), ki);
                    let Some(lhs) = case.lhs.as_ref() else {
                        continue;
                    };
                    let (Some(l), Some(r)) = (self.eval(lhs, &env), self.eval(&case.rhs, &env))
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
                    self.instances.push(ConstraintInstance {
                        family: ci,
                        index: (!i.is_empty()).then_some(i),
                        rows,
                    });
                }
            }
        }
        if !self.diags.is_empty() {
            return None;
        }
        let outputs = self.outputs();
        Some(Program {
            graph: std::mem::take(&mut self.g),
            vars: std::mem::take(&mut self.vars),
            constraint_families: std::mem::take(&mut self.families),
            instances: std::mem::take(&mut self.instances),
            outputs,
            params: self.param_list(),
            formulation: self.formulation,
            stamped: Vec::new(),
        })
    }

    /// Every declared family and let, for reporting.
    fn outputs(&mut self) -> Vec<Output> {
        let m = self.m;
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
                    let idx = (!fi.dims.is_empty()).then(|| unflatten(&fi.dims, k));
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
                indexed: !f.ranges.is_empty(),
                entries,
            });
        }
        for (li, l) in m.lets.iter().enumerate() {
            let mut idx = self.let_order[li].clone();
            idx.sort_unstable();
            let entries = idx
                .into_iter()
                .filter_map(|i| match self.let_state.get(&(li, i.clone())) {
                    Some(LetState::Done(v)) => Some(((!i.is_empty()).then_some(i), val_nodes(v))),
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
        outputs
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
    fn int(&mut self, e: &Expr, env: &Env<'_>) -> Option<i64> {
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
                if let Some(i) = env.int(&id.name) {
                    return Some(i);
                }
                if let Some(v) = env.val(&id.name) {
                    return match v {
                        Val::Int(i) => Some(*i),
                        _ => None,
                    };
                }
                self.params.get(id.name.as_str()).copied()
            }
            ExprKind::Index(id, idx) => self.data_index(&id.name, idx, env, e.span),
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

    /// A member of a scalar data family read as an index (`x[gnss_row[g], gnss_pos[g]]`): its
    /// value from the inputs (in checking mode without data, its placeholder), which must be an
    /// integer. `None` (no diagnostic) while a case is compiled for stamping or planned (both
    /// then decline, and the general expansion evaluates every instance).
    fn data_index(&mut self, name: &str, idx: &[Expr], env: &Env<'_>, span: Span) -> Option<i64> {
        if self.stamping.is_some() || self.lean {
            return None;
        }
        let ix = self.ints(idx, env)?;
        let dims = self.fams.get(name)?.1.dims.clone();
        if ix.len() != dims.len() || ix.iter().zip(&dims).any(|(&i, &(lo, hi))| i < lo || i > hi) {
            // The range diagnostic.
            self.family_value(name, Some((&ix, idx)));
            return None;
        }
        let k = flatten_index(&dims, &ix)?;
        let v = match self.inputs.families.get(name) {
            Some(f) => *f.values.get(k)?,
            // Checking without data: the placeholder value.
            None => match self.family_value(name, Some((&ix, idx)))? {
                Val::S(n) if self.g.node(n).op == crate::lang::graph::Op::Const => self.g.node(n).c,
                _ => return None,
            },
        };
        if v.fract() == 0.0 && v.abs() <= 1e15 {
            return Some(v as i64);
        }
        self.diags.push(
            Diagnostic::new(
                "olivar::lang::index",
                format!(
                    "`{name}{}` is {v}, which is not an integer and cannot be an index",
                    index_text(&ix)
                ),
                span,
                "not an integer",
            )
            .with_help(format!(
                "a data family read inside an index holds integers (give `{name}` whole numbers in the data file)"
            )),
        );
        None
    }

    /// The indices of several index expressions (none if one fails).
    fn ints(&mut self, es: &[Expr], env: &Env<'_>) -> Option<Vec<i64>> {
        let mut out = Vec::with_capacity(es.len());
        for e in es {
            out.push(self.int(e, env)?);
        }
        Some(out)
    }

    fn range_bounds(&mut self, r: &Range) -> Option<(i64, i64)> {
        let lo = self.int(&r.lo, &Env::default())?;
        let hi = self.int(&r.hi, &Env::default())?;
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
        let parts = self.instance_parts();
        let total: i128 = parts
            .iter()
            .map(|&(n, _)| n.min(i128::from(i64::MAX)))
            .sum();
        self.within_cap(total, &parts)
    }

    /// Instances per declared family, let case and constraint case, from the index ranges
    /// alone (a range that cannot be evaluated counts as empty).
    fn instance_parts(&mut self) -> Vec<(i128, Span)> {
        let m = self.m;
        // Per part: the product of its dimensions' lengths (each below MAX_INSTANCES), in
        // i128 so that no product overflows.
        let mut parts: Vec<(i128, Span)> = Vec::new();
        for f in &m.families {
            let mut n = 1i128;
            for r in &f.ranges {
                n *= self
                    .range_bounds(r)
                    .map_or(0, |(lo, hi)| dim_len(lo, hi) as i128);
            }
            parts.push((n, f.name.span));
        }
        let cases = m
            .lets
            .iter()
            .flat_map(|l| &l.cases)
            .chain(m.constraints.iter().flat_map(|c| &c.cases));
        for case in cases {
            let mut n = 1i128;
            for p in &case.pat {
                if let IndexPat::Over { range, .. } = p {
                    n *= self
                        .range_bounds(range)
                        .map_or(0, |(lo, hi)| dim_len(lo, hi) as i128);
                }
            }
            parts.push((n, case.name.span.join(pat_span(case))));
        }
        parts
    }

    fn within_cap(&mut self, total: i128, parts: &[(i128, Span)]) -> bool {
        let cap = if self.lean {
            MAX_PLAN_INSTANCES
        } else {
            MAX_TOTAL_INSTANCES
        };
        if total <= i128::from(cap) {
            return true;
        }
        let Some(&(largest, span)) = parts.iter().max_by_key(|p| p.0) else {
            return true;
        };
        self.diags.push(
            Diagnostic::new(
                "olivar::lang::size",
                format!(
                    "the model would have {total} instances in all{}, more than the {cap} a model may have",
                    self.with_params()
                ),
                span,
                format!("the largest part: {largest} instances"),
            )
            .with_help(format!(
                "use smaller parameter values or split the problem (at most {MAX_INSTANCES} instances per family and {cap} in all, families, let cases and constraint cases together)"
            )),
        );
        false
    }

    /// Every index a case covers (the Cartesian product of its dimensions, row-major), each
    /// with the bindings of the case's index variables.
    fn case_indices(&mut self, case: &'a Case) -> Option<Vec<(Vec<i64>, Env<'a>)>> {
        let mut out: Vec<(Vec<i64>, Env<'a>)> = vec![(Vec::new(), Env::default())];
        for p in &case.pat {
            let (lo, hi, var) = match p {
                IndexPat::At(e) => {
                    let i = self.int(e, &Env::default())?;
                    (i, i, None)
                }
                IndexPat::Over { var, range } => {
                    let (lo, hi) = self.range_bounds(range)?;
                    (lo, hi, Some(var.name.as_str()))
                }
            };
            let width = if hi >= lo { (hi - lo + 1) as usize } else { 0 };
            if out.len().saturating_mul(width) > MAX_INSTANCES as usize {
                self.diags.push(
                    Diagnostic::new(
                        "olivar::lang::index",
                        format!(
                            "`{}` has too many instances{}",
                            case.name.name,
                            self.with_params()
                        ),
                        pat_span(case),
                        "too many instances",
                    )
                    .with_help(format!("at most {MAX_INSTANCES} instances per case")),
                );
                return None;
            }
            let mut next = Vec::with_capacity(out.len() * width);
            for (idx, env) in &out {
                for i in lo..=hi {
                    let mut idx = idx.clone();
                    idx.push(i);
                    let mut env = env.clone();
                    if let Some(v) = var {
                        env.ints.push((v, i));
                    }
                    next.push((idx, env));
                }
            }
            out = next;
        }
        Some(out)
    }

    /// Flat (row-major) positions of the members of family `fi` that the model's `fixed`
    /// statements hold, reporting members that do not exist.
    fn held_members(&mut self, fi: usize, dims: &[(i64, i64)], texts: &[String]) -> Vec<usize> {
        let m = self.m;
        let f = &m.families[fi];
        let mut out = Vec::new();
        for h in m.holds.iter().filter(|h| h.name.name == f.name.name) {
            if h.index.is_empty() {
                let count: usize = dims.iter().map(|&(lo, hi)| dim_len(lo, hi)).product();
                out.extend(0..count);
                continue;
            }
            if h.index.len() != dims.len() {
                continue;
            }
            let Some(idx) = self.ints(&h.index, &Env::default()) else {
                continue;
            };
            match flatten_index(dims, &idx) {
                Some(k) => out.push(k),
                None => {
                    let ranges: Vec<String> = dims
                        .iter()
                        .zip(texts)
                        .map(|(&(lo, hi), t)| format!("{t} (= {lo}..={hi})"))
                        .collect();
                    let p = param_text(&self.param_list());
                    self.diags.push(
                        Diagnostic::new(
                            "olivar::lang::hold",
                            format!(
                                "`fixed` names {}, which does not exist{}",
                                show_index(&f.name.name, &idx),
                                if p.is_empty() {
                                    String::new()
                                } else {
                                    format!(" (with {p})")
                                }
                            ),
                            h.span,
                            "no such member",
                        )
                        .with_label(f.name.span, "declared here")
                        .with_help(format!(
                            "`{}` exists for indices {}",
                            f.name.name,
                            ranges.join(" x ")
                        )),
                    );
                }
            }
        }
        out.sort_unstable();
        out.dedup();
        out
    }

    fn declare_family(&mut self, fi: usize) {
        let m = self.m;
        let f = &m.families[fi];
        let name = f.name.name.as_str();
        let Some((dims, range_texts)) = self.family_ranges(f) else {
            return;
        };
        let count = dims
            .iter()
            .fold(1usize, |c, &(lo, hi)| c.saturating_mul(dim_len(lo, hi)));
        if count > MAX_INSTANCES as usize {
            self.diags.push(
                Diagnostic::new(
                    "olivar::lang::index",
                    format!("`{name}` has too many instances{}", self.with_params()),
                    f.name.span,
                    "too many instances",
                )
                .with_help(format!("at most {MAX_INSTANCES} instances per family")),
            );
            return;
        }
        let bounds = match &f.bounds {
            None => None,
            Some(b) => match self.family_bounds(name, b) {
                Some(b) => Some(b),
                None => return,
            },
        };
        let held_all = f.role == Role::Free && self.inputs.held.iter().any(|h| h == name);
        let held = if f.role == Role::Free {
            self.held_members(fi, &dims, &range_texts)
        } else {
            Vec::new()
        };
        let data = self.inputs.families.get(name);
        if data.is_none() && !self.check_only && (f.role != Role::Free || !held.is_empty()) {
            self.diags.push(missing_data(f));
            return;
        }
        let rows = if f.kind == Kind::Point { 2 } else { 1 };
        let inst = if self.lean {
            FamilyInst {
                dims,
                range_texts,
                nodes: Vec::new(),
                template: Some(if rows == 2 { Val::P(0, 0) } else { Val::S(0) }),
                held: if held_all { (0..count).collect() } else { held },
            }
        } else {
            let mut next_held = held.iter().peekable();
            let nodes = (0..count)
                .map(|k| {
                    let is_held = held_all || next_held.next_if(|&&h| h == k).is_some();
                    self.member(f, &dims, k, data, is_held, bounds)
                })
                .collect();
            FamilyInst {
                dims,
                range_texts,
                nodes,
                template: None,
                held: Vec::new(),
            }
        };
        self.fams.insert(name, (fi, inst));
    }

    /// The bounds of every range of `f` and its source text, or `None` (with a diagnostic)
    /// when a bound cannot be evaluated.
    fn family_ranges(&mut self, f: &FamilyDecl) -> Option<FamilyRanges> {
        let mut dims = Vec::with_capacity(f.ranges.len());
        let mut range_texts = Vec::with_capacity(f.ranges.len());
        for r in &f.ranges {
            dims.push(self.range_bounds(r)?);
            let src = &self.m.source.text;
            let text = src.get(r.span.offset..r.span.offset + r.span.len);
            range_texts.push(text.unwrap_or("").to_string());
        }
        Some((dims, range_texts))
    }

    /// The node of member `k` (flat) of family `f`: a variable for a measured or free
    /// member (named `x[i, j].x`, valued from `data`), a constant for a fixed, data or held
    /// one.
    fn member(
        &mut self,
        f: &FamilyDecl,
        dims: &[(i64, i64)],
        k: usize,
        data: Option<&FamilyValues>,
        is_held: bool,
        bounds: Option<(f64, f64)>,
    ) -> Val {
        let rows = if f.kind == Kind::Point { 2 } else { 1 };
        let mut comps = [0u32; 2];
        for (c, comp) in comps.iter_mut().enumerate().take(rows) {
            let flat = k * rows + c;
            let value = data.and_then(|d| d.values.get(flat).copied());
            let value = value.unwrap_or(if f.role == Role::Free { 0.0 } else { 1.0 });
            *comp = match f.role {
                Role::Free if is_held => self.g.konst(value),
                Role::Measured | Role::Free => {
                    let vi = self.vars.len() as u32;
                    let idx = if dims.is_empty() {
                        String::new()
                    } else {
                        index_text(&unflatten(dims, k))
                    };
                    let component = match (rows, c) {
                        (2, 0) => ".x",
                        (2, _) => ".y",
                        _ => "",
                    };
                    let (role, variance) = if f.role == Role::Measured {
                        let v = data.and_then(|d| d.variances.get(flat).copied());
                        (VarRole::Measured, v.unwrap_or(1.0))
                    } else {
                        (VarRole::Free, 0.0)
                    };
                    self.vars.push(ProgVar {
                        name: format!("{}{idx}{component}", f.name.name),
                        role,
                        value,
                        variance,
                        bounds,
                    });
                    self.g.var(vi, value)
                }
                Role::Fixed | Role::Data => self.g.konst(value),
            };
        }
        if rows == 2 {
            Val::P(comps[0], comps[1])
        } else {
            Val::S(comps[0])
        }
    }

    /// The values of a family's `in [lower, upper]`: constants (numbers, parameters, fixed
    /// and data values), not NaN, `lower <= upper`; otherwise a diagnostic and `None`.
    fn family_bounds(&mut self, name: &str, (lower, upper): &(Expr, Expr)) -> Option<(f64, f64)> {
        let mut vals = [0.0; 2];
        for (v, e) in vals.iter_mut().zip([lower, upper]) {
            let value = match self.eval(e, &Env::default())? {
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

    fn circular(&mut self, li: usize, idx: &[i64], use_span: Span) {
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
        self.let_state.insert((li, idx.to_vec()), LetState::Failed);
    }

    /// The value of `li[idx]`, evaluating it (and whatever it needs) first if need be.
    fn let_value(&mut self, li: usize, idx: &[i64], use_span: Span) -> Option<Val> {
        let key = (li, idx.to_vec());
        match self.let_state.get(&key) {
            Some(LetState::Done(v)) => return Some(v.clone()),
            Some(LetState::Failed) => return None,
            Some(LetState::InProgress) => {
                self.circular(li, idx, use_span);
                return None;
            }
            None => {}
        }
        if !self.let_domains[li].contains_key(idx) {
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
        self.force(li, idx.to_vec());
        match self.let_state.get(&key) {
            Some(LetState::Done(v)) => Some(v.clone()),
            _ => None,
        }
    }

    /// Evaluate `li[idx]` and every let value it depends on, depth first with an explicit
    /// work stack (no recursion, so chains of any length work: `s[n] = s[n+1] + x[n]` for
    /// N = 10^5 is a 10^5-deep dependency chain). A dependency on a value still being
    /// evaluated, i.e. one on the current path, is a real cycle.
    fn force(&mut self, li: usize, idx: Vec<i64>) {
        // (let, index, dependencies already pushed)
        let mut stack: Vec<(usize, Vec<i64>, bool)> = vec![(li, idx, false)];
        while let Some((l, i, expanded)) = stack.last().cloned() {
            let key = (l, i);
            match self.let_state.get(&key) {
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
            let (l, i) = key;
            if expanded {
                stack.pop();
                self.evaluate_let(l, &i);
                continue;
            }
            if let Some(top) = stack.last_mut() {
                top.2 = true;
            }
            self.let_state.insert((l, i.clone()), LetState::InProgress);
            let deps = self.let_deps(l, &i);
            // Reversed, so that dependencies are evaluated in the order they are written.
            for (l2, i2, span) in deps.into_iter().rev() {
                match self.let_state.get(&(l2, i2.clone())) {
                    Some(LetState::InProgress) => self.circular(l2, &i2, span),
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

    /// The bindings of let `li`'s case `ki` at index `idx`.
    fn case_env(&self, li: usize, ki: usize, idx: &[i64]) -> Env<'a> {
        let m = self.m;
        let case = &m.lets[li].cases[ki];
        let mut env = Env::default();
        for (p, &i) in case.pat.iter().zip(idx) {
            if let IndexPat::Over { var, .. } = p {
                env.ints.push((var.name.as_str(), i));
            }
        }
        env
    }

    /// Evaluate one let value whose dependencies are all evaluated (or failed).
    fn evaluate_let(&mut self, li: usize, idx: &[i64]) {
        let m = self.m;
        let l = &m.lets[li];
        let key = (li, idx.to_vec());
        let Some(&ki) = self.let_domains[li].get(idx) else {
            self.let_state.insert(key, LetState::Failed);
            return;
        };
        let case = &l.cases[ki];
        let env = self.case_env(li, ki, idx);
        let v = self.eval(&case.rhs, &env);
        if matches!(self.let_state.get(&key), Some(LetState::Failed)) {
            return;
        }
        let Some(v) = v else {
            self.let_state.insert(key, LetState::Failed);
            return;
        };
        let v = if self.formulation == Formulation::Lifted {
            self.lift(li, idx, v)
        } else {
            v
        };
        self.let_state.insert(key, LetState::Done(v));
    }

    /// The let values that `li[idx]`'s definition reads, with the span of each use (names
    /// resolve as in [`Ex::eval`]).
    fn let_deps(&mut self, li: usize, idx: &[i64]) -> Vec<(usize, Vec<i64>, Span)> {
        let m = self.m;
        let l = &m.lets[li];
        let Some(&ki) = self.let_domains[li].get(idx) else {
            return Vec::new();
        };
        let case = &l.cases[ki];
        let env = self.case_env(li, ki, idx);
        let mut out = Vec::new();
        self.collect_deps(&case.rhs, &env, &mut out, 0);
        out
    }

    fn collect_deps(
        &mut self,
        e: &Expr,
        env: &Env<'_>,
        out: &mut Vec<(usize, Vec<i64>, Span)>,
        depth: usize,
    ) {
        match &e.kind {
            ExprKind::Num { .. } => {}
            ExprKind::Name(id) => {
                if env.int(&id.name).is_some()
                    || env.val(&id.name).is_some()
                    || self.params.contains_key(id.name.as_str())
                    || self.fams.contains_key(id.name.as_str())
                {
                    return;
                }
                if let Some(&l2) = self.lets.get(id.name.as_str()) {
                    out.push((l2, Vec::new(), id.span));
                }
            }
            ExprKind::Index(id, idx) => {
                if self.fams.contains_key(id.name.as_str()) {
                    return;
                }
                let Some(&l2) = self.lets.get(id.name.as_str()) else {
                    return;
                };
                if let Some(i) = self.ints(idx, env) {
                    out.push((l2, i, e.span));
                }
            }
            ExprKind::Tuple(a, b) | ExprKind::Bin(_, a, b) => {
                self.collect_deps(a, env, out, depth);
                self.collect_deps(b, env, out, depth);
            }
            ExprKind::Neg(a) | ExprKind::Component(a, _) => self.collect_deps(a, env, out, depth),
            ExprKind::Call(f, args) => {
                for a in args {
                    self.collect_deps(a, env, out, depth);
                }
                // A user function's body reads lets too (its parameters are bound by the
                // call; the index variables of the caller are not visible in it).
                let m = self.m;
                if depth < MAX_CALL_DEPTH
                    && let Some(fd) = m.functions.iter().find(|d| d.name.name == f.name)
                {
                    let inner = Env {
                        ints: Vec::new(),
                        vals: fd
                            .params
                            .iter()
                            .zip(args)
                            .map(|(p, a)| {
                                (p.name.as_str(), Val::Int(self.int(a, env).unwrap_or(0)))
                            })
                            .collect(),
                    };
                    self.collect_deps(&fd.body, &inner, out, depth + 1);
                }
            }
        }
    }

    fn lift(&mut self, li: usize, idx: &[i64], v: Val) -> Val {
        let name = &self.m.lets[li].name;
        let base = if idx.is_empty() {
            name.clone()
        } else {
            format!("{name}{}", index_text(idx))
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
            self.instances.push(ConstraintInstance {
                family: fam,
                index: (!idx.is_empty()).then(|| idx.to_vec()),
                rows,
            });
        }
        if out.len() == 2 {
            Val::P(out[0], out[1])
        } else {
            Val::S(out[0])
        }
    }

    fn family_value(&mut self, name: &str, idx: Option<(&[i64], &[Expr])>) -> Option<Val> {
        let (fi, inst) = self.fams.get(name)?;
        let fi = *fi;
        let Some((idx, exprs)) = idx else {
            if self.stamping.is_some() {
                let v = inst.nodes.first().or(inst.template.as_ref()).cloned();
                return v.and_then(|v| self.stamp_input(fi, 0, &v));
            }
            return inst.nodes.first().cloned();
        };
        if idx.len() != inst.dims.len() {
            return None;
        }
        let bad = idx
            .iter()
            .zip(&inst.dims)
            .position(|(&i, &(lo, hi))| i < lo || i > hi);
        let Some(d) = bad else {
            let k = flatten_index(&inst.dims, idx)?;
            if self.stamping.is_some() {
                let v = inst.nodes.get(k).or(inst.template.as_ref()).cloned();
                return v.and_then(|v| self.stamp_input(fi, k, &v));
            }
            return inst.nodes.get(k).cloned();
        };
        let (i, (lo, hi)) = (idx[d], inst.dims[d]);
        let text = inst.range_texts[d].clone();
        let span = exprs.get(d).map_or(Span::new(0, 0), |e| e.span);
        let f = &self.m.families[fi];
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
        let (message, help) = if idx.len() == 1 {
            (
                format!("index {i} is outside the declared range of `{name}`, {text}{concrete}"),
                format!("`{name}` exists for indices {lo} to {hi}"),
            )
        } else {
            (
                format!(
                    "index {i} is outside the declared range of `{name}`'s dimension {}, {text}{concrete}",
                    d + 1
                ),
                format!("`{name}`'s dimension {} runs from {lo} to {hi}", d + 1),
            )
        };
        let mut dg = Diagnostic::new(
            "olivar::lang::index",
            message,
            span,
            format!("{name}{} does not exist", index_text(idx)),
        )
        .with_help(help);
        if let Some(r) = f.ranges.get(d) {
            dg = dg.with_label(r.span, "declared range");
        }
        self.diags.push(dg);
        None
    }

    fn eval(&mut self, e: &Expr, env: &Env<'_>) -> Option<Val> {
        match &e.kind {
            ExprKind::Num { value, unit, .. } => {
                Some(Val::S(self.g.konst(value * unit_factor(*unit))))
            }
            ExprKind::Name(id) => {
                if let Some(i) = env.int(&id.name) {
                    return Some(Val::Int(i));
                }
                if let Some(v) = env.val(&id.name) {
                    return Some(v.clone());
                }
                if let Some(&p) = self.params.get(id.name.as_str()) {
                    return Some(Val::Int(p));
                }
                if self.fams.contains_key(id.name.as_str()) {
                    return self.family_value(&id.name, None);
                }
                if let Some(&li) = self.lets.get(id.name.as_str()) {
                    return self.let_value(li, &[], id.span);
                }
                if id.name == "pi" {
                    return Some(Val::S(self.g.konst(std::f64::consts::PI)));
                }
                None
            }
            ExprKind::Index(id, idx) => {
                let i = self.ints(idx, env)?;
                if self.fams.contains_key(id.name.as_str()) {
                    return self.family_value(&id.name, Some((&i, idx)));
                }
                let li = *self.lets.get(id.name.as_str())?;
                self.let_value(li, &i, e.span)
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
                let m = self.m;
                if let Some(fd) = m.functions.iter().find(|d| d.name.name == f.name) {
                    if fd.params.len() != args.len() || self.call_depth >= MAX_CALL_DEPTH {
                        return None;
                    }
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
                            self.eval(a, env)?
                        };
                        inner.vals.push((p.name.as_str(), v));
                    }
                    self.call_depth += 1;
                    let r = self.eval(&fd.body, &inner);
                    self.call_depth -= 1;
                    return r;
                }
                if f.name == "obs" || f.name == "sigma" {
                    return self.observation(&f.name, args.first()?, env);
                }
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

    /// `obs(m)` / `sigma(m)` of a measured member `m` (the checker allows nothing else): its
    /// observation or `sqrt(variance)` from the data, as constants.
    fn observation(&mut self, what: &str, a: &Expr, env: &Env<'_>) -> Option<Val> {
        let (id, exprs) = match &a.kind {
            ExprKind::Name(id) => (id, None),
            ExprKind::Index(id, es) => (id, Some(es)),
            _ => return None,
        };
        let idx = match exprs {
            Some(es) => self.ints(es, env)?,
            None => Vec::new(),
        };
        // The member itself: its range is checked (with a diagnostic) and its kind known.
        let member = self.family_value(&id.name, exprs.map(|es| (&idx[..], &es[..])))?;
        let (_, inst) = self.fams.get(id.name.as_str())?;
        let k = if inst.dims.is_empty() {
            0
        } else {
            flatten_index(&inst.dims, &idx)?
        };
        let rows = if matches!(member, Val::P(..)) { 2 } else { 1 };
        let data = self.inputs.families.get(id.name.as_str());
        let mut comps = [0u32; 2];
        for (c, comp) in comps.iter_mut().enumerate().take(rows) {
            let flat = k * rows + c;
            let value = if what == "obs" {
                data.and_then(|d| d.values.get(flat).copied())
                    .unwrap_or(1.0)
            } else {
                data.and_then(|d| d.variances.get(flat).copied())
                    .unwrap_or(1.0)
                    .sqrt()
            };
            *comp = self.g.konst(value);
        }
        Some(if rows == 2 {
            Val::P(comps[0], comps[1])
        } else {
            Val::S(comps[0])
        })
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

/// `[3]` or `[1, 2]`.
fn index_text(idx: &[i64]) -> String {
    let parts: Vec<String> = idx.iter().map(i64::to_string).collect();
    format!("[{}]", parts.join(", "))
}

fn show_index(name: &str, idx: &[i64]) -> String {
    if idx.is_empty() {
        format!("`{name}`")
    } else {
        format!("`{name}{}`", index_text(idx))
    }
}

fn dim_len(lo: i64, hi: i64) -> usize {
    if hi >= lo { (hi - lo + 1) as usize } else { 0 }
}

/// Row-major position of `idx` in a family of `dims`, if it exists.
fn flatten_index(dims: &[(i64, i64)], idx: &[i64]) -> Option<usize> {
    let mut k = 0usize;
    for (&i, &(lo, hi)) in idx.iter().zip(dims) {
        if i < lo || i > hi {
            return None;
        }
        k = k * dim_len(lo, hi) + (i - lo) as usize;
    }
    Some(k)
}

/// The index at row-major position `k` of a family of `dims`.
fn unflatten(dims: &[(i64, i64)], mut k: usize) -> Vec<i64> {
    let mut out = vec![0; dims.len()];
    for (d, &(lo, hi)) in dims.iter().enumerate().rev() {
        let w = dim_len(lo, hi).max(1);
        out[d] = lo + (k % w) as i64;
        k /= w;
    }
    out
}

fn pat_span(c: &Case) -> Span {
    match (c.pat.first(), c.pat.last()) {
        (Some(a), Some(b)) => one_pat_span(a).join(one_pat_span(b)),
        _ => c.name.span,
    }
}

fn one_pat_span(p: &IndexPat) -> Span {
    match p {
        IndexPat::At(e) => e.span,
        IndexPat::Over { range, .. } => range.span,
    }
}

fn describe_domain(idx: &[Vec<i64>]) -> String {
    let mut v: Vec<&Vec<i64>> = idx.iter().filter(|i| !i.is_empty()).collect();
    v.sort_unstable();
    if v.is_empty() {
        return "no index".into();
    }
    if v[0].len() == 1 {
        let w: Vec<i64> = v.iter().map(|i| i[0]).collect();
        let contiguous = w.windows(2).all(|p| p[1] == p[0] + 1);
        return if contiguous {
            format!("indices {}..={}", w[0], w[w.len() - 1])
        } else {
            format!("{} indices from {} to {}", w.len(), w[0], w[w.len() - 1])
        };
    }
    format!(
        "{} indices from {} to {}",
        v.len(),
        index_text(v[0]),
        index_text(v[v.len() - 1])
    )
}
