//! Instantiation of checked models onto the engine (inline or lifted formulation).
//!
//! A [`lang::Program`] (the model expanded for concrete parameters and data) becomes an
//! [`engine::Problem`]: one engine variable per measured, free or lifted scalar, and one
//! [`TapeBlock`] per constraint instance. Each block
//! evaluates a flat instruction tape compiled from the expression graph for any engine scalar,
//! so dual numbers give exact Jacobians and Hessians (reverse-mode f64 sweeps for first-order
//! duals, cached second partials for hyper-duals; see `tape.rs`). Instances of equal structure
//! share one tape.

mod data;
mod ordering;
mod planned;
mod solution;
mod tape;

pub use data::parse_data;
pub use ordering::grid_dissection;
pub use planned::{Planned, instantiate_plan};
pub use solution::{
    BoundResult, BoundSide, FamilyKind, FamilyResult, FamilyRole, IndexValue, InequalityInstance,
    InequalityResult, MultiplierResult, ReportStatus, SettingsReport, SolutionReport,
    StatisticsReport,
};
pub use tape::TapeBlock;

use std::collections::HashMap;

use crate::engine::{self, BlockId, InequalityId, Problem, Settings, VarId};
use crate::lang::{self, CheckedModel, Formulation, Inputs, Program, Source, VarRole};

/// Which list of a data file's family entry, named by its JSON key.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ValueList {
    /// `values`.
    Values,
    /// `value` (one for every member).
    Value,
    /// `variances`.
    Variances,
}

impl std::fmt::Display for ValueList {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            ValueList::Values => "values",
            ValueList::Value => "value",
            ValueList::Variances => "variances",
        })
    }
}

/// Errors of instantiation and of data files.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// The model or its data has language diagnostics.
    #[error(transparent)]
    Lang(#[from] lang::Error),
    /// The engine rejected the problem.
    #[error(transparent)]
    Engine(#[from] engine::Error),
    /// The data file is not valid JSON or not of the expected shape.
    #[error("data file: {0}")]
    Json(String),
    /// A top-level key other than params, measured, free, fixed, data.
    #[error("data file: unknown section \"{0}\" (expected params, measured, free, fixed, data)")]
    UnknownSection(String),
    /// A parameter the model does not declare.
    #[error("data file: the model has no parameter `{0}`")]
    UnknownParam(String),
    /// A parameter value that is not an integer.
    #[error("data file: parameter `{name}` must be an integer, found {value}")]
    BadParam {
        /// Parameter.
        name: String,
        /// What was found.
        value: String,
    },
    /// A family the model does not declare.
    #[error("data file: section \"{section}\" names `{name}`, which the model does not declare")]
    UnknownFamily {
        /// Section.
        section: String,
        /// Family name.
        name: String,
    },
    /// A family in the wrong section.
    #[error("data file: `{name}` is declared {declared} but appears in \"{section}\"")]
    WrongSection {
        /// Family name.
        name: String,
        /// Its declared role.
        declared: String,
        /// The section it appears in.
        section: String,
    },
    /// A parameter needed to size a family has no value.
    #[error(
        "data file: cannot size `{family}[{range}]`: parameter `{param}` has no value (give it in \"params\" or with --param {param}=...)"
    )]
    MissingParams {
        /// Family.
        family: String,
        /// Its declared range, as written.
        range: String,
        /// The parameter without a value.
        param: String,
    },
    /// A parameter value below the minimum the model declares for it.
    #[error(
        "parameter `{name}` = {value} is below its declared minimum {min} ({declared}: `param {name} >= {min}`)"
    )]
    ParamBelowMinimum {
        /// Parameter.
        name: String,
        /// The value given.
        value: i64,
        /// Its declared minimum.
        min: i64,
        /// Where it is declared (`file:line`).
        declared: String,
    },
    /// A parameter given (e.g. with `--param`) that the model does not declare.
    #[error("the model {file} has no parameter `{name}`{}", did_you_mean(.suggestion))]
    UnknownParamGiven {
        /// The name given.
        name: String,
        /// The model file.
        file: String,
        /// A declared parameter with a similar name.
        suggestion: Option<String>,
    },
    /// A family's index range overflows 64-bit integers for the given parameters.
    #[error("data file: the range of `{family}[{range}]` overflows 64-bit integers with {params}")]
    RangeOverflow {
        /// Family.
        family: String,
        /// Its declared range, as written.
        range: String,
        /// The parameter values, `N = ...`.
        params: String,
    },
    /// A family with more instances than a model may have.
    #[error(
        "data file: `{family}[{range}]` would have {} instances (indices {lo}..={hi}) with {params}; a family may have at most {}",
        i128::from(*hi) - i128::from(*lo) + 1,
        lang::MAX_INSTANCES
    )]
    TooManyInstances {
        /// Family.
        family: String,
        /// Its declared range, as written.
        range: String,
        /// First index.
        lo: i64,
        /// Last index.
        hi: i64,
        /// The parameter values, `N = ...`.
        params: String,
    },
    /// Declared families with more instances together than a model may have.
    #[error(
        "data file: the model's families would have {total} instances in all with {params}; a model may have at most {}",
        lang::MAX_TOTAL_INSTANCES
    )]
    TooManyInstancesInAll {
        /// Instances of all declared families together.
        total: i128,
        /// The parameter values, `N = ...`.
        params: String,
    },
    /// An array of the wrong length.
    #[error(
        "data file: `{family}` {what} has {found} entries, but the model needs {expected} (indices {first}..={})",
        i128::from(*first) + *expected as i128 - 1
    )]
    WrongLength {
        /// Family.
        family: String,
        /// Values or variances.
        what: ValueList,
        /// Entries needed.
        expected: usize,
        /// Entries found.
        found: usize,
        /// First index.
        first: i64,
    },
    /// The JSON text does not parse inside a family's entry (e.g. `1e999`, out of f64 range,
    /// or a bare `NaN`, which JSON does not have).
    #[error("data file: `{family}{index}`: {reason} (at {path}, line {line} column {column})")]
    BadNumber {
        /// Family.
        family: String,
        /// Index text, e.g. `[3]` or `[2].x` (empty for an unindexed family; `[entry k]` when
        /// the first index needs parameters that could not be read).
        index: String,
        /// JSON path from the data file's section, e.g. `measured.x.values[1][1]`.
        path: String,
        /// What is wrong.
        reason: String,
        /// 1-based line.
        line: usize,
        /// 1-based column.
        column: usize,
    },
    /// A value that is not a finite number of the right shape.
    #[error("data file: `{family}{index}`: {reason}")]
    BadValue {
        /// Family.
        family: String,
        /// Index text, e.g. `[3]` or `[2].x`.
        index: String,
        /// What is wrong.
        reason: String,
    },
    /// A variance that is not finite and positive.
    #[error("data file: `{family}{index}` has variance {value}; variances must be finite and > 0")]
    BadVariance {
        /// Family.
        family: String,
        /// Index text.
        index: String,
        /// The value.
        value: f64,
    },
    /// A constraint instance reads no variable and evaluates to NaN or an infinity.
    #[error(
        "constraint `{name}` reads no measured or free quantity and evaluates to {residual}: check the fixed and data values it reads (e.g. sqrt of a negative number, a division by zero)"
    )]
    NonFiniteConstraint {
        /// Instance name, e.g. `k` or `k[3]`.
        name: String,
        /// Its residual (NaN or infinite).
        residual: f64,
    },
    /// A constraint instance reads no variable and does not hold.
    #[error("constraint `{name}` reads no measured or free quantity and has residual {residual}")]
    ConstantConstraint {
        /// Instance name.
        name: String,
        /// Its residual.
        residual: f64,
    },
}

fn did_you_mean(s: &Option<String>) -> String {
    s.as_ref()
        .map(|c| format!("; did you mean `{c}`?"))
        .unwrap_or_default()
}

/// A model instantiated onto the engine.
pub struct Instance {
    /// The expanded program.
    pub program: Program,
    /// The engine problem.
    pub problem: Problem,
    /// Engine variable of each program variable.
    pub var_ids: Vec<VarId>,
    /// For each engine block: the program instance it came from.
    pub block_instance: Vec<usize>,
    /// Engine blocks of each program constraint family (empty for inequality families).
    pub family_blocks: Vec<Vec<BlockId>>,
    /// For each engine inequality block: the program instance it came from.
    pub inequality_instance: Vec<usize>,
    /// Engine inequality blocks of each program constraint family (empty for equalities).
    pub family_inequalities: Vec<Vec<InequalityId>>,
    /// Number of distinct compiled tapes.
    pub distinct_tapes: usize,
    /// The compiled block of each engine block (tapes are shared, so this is cheap).
    pub blocks: Vec<TapeBlock>,
}

/// Load, check, expand and instantiate a model with its data file.
pub fn instantiate_files(
    source: &Source,
    data_json: &str,
    params: &HashMap<String, i64>,
    formulation: Formulation,
) -> Result<Instance, Error> {
    let checked = lang::load(source, None)?;
    let inputs = parse_data(&checked, data_json, params)?;
    instantiate(&checked, &inputs, formulation)
}

/// Expand a checked model with inputs and build the engine problem.
pub fn instantiate(
    checked: &CheckedModel,
    inputs: &Inputs,
    formulation: Formulation,
) -> Result<Instance, Error> {
    let program = lang::expand(checked, inputs, formulation, false).map_err(|d| {
        lang::Error::Diagnostics {
            file: checked.source.name.clone(),
            diagnostics: d
                .into_iter()
                .map(|x| x.with_source(&checked.source))
                .collect(),
        }
    })?;
    build(program)
}

fn instance_name(program: &Program, k: usize) -> String {
    let inst = &program.instances[k];
    let fam = &program.constraint_families[inst.family];
    let base = if fam.definition {
        format!("def {}", fam.name)
    } else {
        fam.name.clone()
    };
    match &inst.index {
        Some(i) => {
            let parts: Vec<String> = i.iter().map(i64::to_string).collect();
            format!("{base}[{}]", parts.join(", "))
        }
        None => base,
    }
}

/// `family[i, j]` for instance `pos` of a stamped case over `dims`, without `format!`.
fn stamped_name(family: &str, dims: &[(i64, i64)], pos: usize) -> compact_str::CompactString {
    let mut s = compact_str::CompactString::with_capacity(family.len() + 8 * dims.len() + 2);
    s.push_str(family);
    if dims.is_empty() {
        return s;
    }
    let mut idx = [0i64; 8];
    let mut rest = pos;
    let d = dims.len().min(idx.len());
    for (slot, &(lo, hi)) in idx[..d].iter_mut().zip(dims).rev() {
        let w = if hi >= lo { (hi - lo + 1) as usize } else { 1 };
        *slot = lo + (rest % w) as i64;
        rest /= w;
    }
    let mut buf = itoa::Buffer::new();
    s.push('[');
    for (i, v) in idx[..d].iter().enumerate() {
        if i > 0 {
            s.push_str(", ");
        }
        s.push_str(buf.format(*v));
    }
    s.push(']');
    s
}

/// [`instantiate`] by stamping compiled cases ([`lang::expand_stamped`]) where the model
/// allows it (no lets, no inequalities, index variables only in subscripts), else the general
/// expansion: the same problem, built without per-instance expression graphs.
pub fn instantiate_stamped(checked: &CheckedModel, inputs: &Inputs) -> Result<Instance, Error> {
    match lang::expand_stamped(checked, inputs) {
        Some(program) => build(program),
        None => instantiate(checked, inputs, Formulation::Lifted),
    }
}

/// Build the engine problem of an expanded program.
pub fn build(program: Program) -> Result<Instance, Error> {
    let mut problem = Problem::new();
    let var_ids: Vec<VarId> = program
        .vars
        .iter()
        .map(|v| match v.role {
            VarRole::Measured => problem.measured(v.name.clone(), v.value, v.variance),
            VarRole::Free | VarRole::Lifted => problem.free(v.name.clone(), v.value),
            VarRole::Fixed => problem.fixed(v.name.clone(), v.value),
        })
        .collect();
    for (v, &id) in program.vars.iter().zip(&var_ids) {
        if let Some((lower, upper)) = v.bounds {
            problem.set_bounds(id, lower, upper)?;
        }
    }
    let mut compiler = tape::Compiler::new(&program.graph);
    let mut block_instance = Vec::new();
    let mut blocks = Vec::new();
    let mut family_blocks = vec![Vec::new(); program.constraint_families.len()];
    let mut family_inequalities = vec![Vec::new(); program.constraint_families.len()];
    let mut inequality_instance = Vec::new();
    for (k, inst) in program.instances.iter().enumerate() {
        let inequality = program.constraint_families[inst.family].inequality;
        if inst.rows.iter().all(|&r| program.graph.is_const(r)) {
            let values: Vec<f64> = inst.rows.iter().map(|&r| program.graph.node(r).c).collect();
            // NaN compares false both ways, so it is looked for first (`f64::max` would skip it
            // and the constraint would be dropped as satisfied).
            if let Some(&residual) = values.iter().find(|x| !x.is_finite()) {
                return Err(Error::NonFiniteConstraint {
                    name: instance_name(&program, k),
                    residual,
                });
            }
            let residual = if inequality {
                // A constant inequality `g <= 0` holds or does not: only a violation counts.
                values.iter().fold(0.0f64, |m, x| m.max(*x))
            } else {
                values.iter().fold(0.0f64, |m, x| m.max(x.abs()))
            };
            if residual <= 1e-9 {
                continue;
            }
            return Err(Error::ConstantConstraint {
                name: instance_name(&program, k),
                residual,
            });
        }
        let c = compiler.compile(&inst.rows);
        let vars: Vec<VarId> = c.vars.iter().map(|&v| var_ids[v as usize]).collect();
        if inequality {
            let id = problem.add_inequality(instance_name(&program, k), &vars, c.block)?;
            inequality_instance.push(k);
            family_inequalities[inst.family].push(id);
            continue;
        }
        blocks.push(c.block.clone());
        let id = problem.add_block(instance_name(&program, k), &vars, c.block)?;
        block_instance.push(k);
        family_blocks[inst.family].push(id);
    }
    let mut distinct_tapes = compiler.distinct_tapes();
    // Stamped cases: one tape per case, placed once per instance.
    let mut k = program.instances.len();
    let mut vars = Vec::new();
    for case in &program.stamped {
        let n = case.len();
        if n == 0 || case.inputs == 0 {
            k += n;
            continue;
        }
        let mut compiler = tape::Compiler::new(&case.graph);
        let c = compiler.compile(&case.rows);
        distinct_tapes += 1;
        let block = std::sync::Arc::new(c.block);
        let fam = &program.constraint_families[case.family].name;
        for (pos, chunk) in case.vars.chunks(case.inputs).enumerate() {
            vars.clear();
            vars.extend(c.vars.iter().map(|&s| var_ids[chunk[s as usize] as usize]));
            let name = stamped_name(fam, &case.dims, pos);
            let id = problem.add_shared_block(name, &vars, &block)?;
            blocks.push((*block).clone());
            block_instance.push(k);
            family_blocks[case.family].push(id);
            k += 1;
        }
    }
    if let Some((rows, cols, sites)) = grid_family(&program, &var_ids)
        && let Some((order, _)) = ordering::grid_order(&problem, rows, cols, &sites)
    {
        problem.set_elimination_order(&order)?;
    }
    Ok(Instance {
        program,
        problem,
        var_ids,
        block_instance,
        family_blocks,
        inequality_instance,
        family_inequalities,
        distinct_tapes,
        blocks,
    })
}

/// The free family of two indices with the most engine variables, as a grid: `(rows, cols,
/// sites)`, `sites[s]` the engine variables of member `s` (row-major; empty where held).
/// `None` when the model has none, or its members do not fill their index box.
fn grid_family(program: &Program, var_ids: &[VarId]) -> Option<(usize, usize, Vec<Vec<VarId>>)> {
    let mut best: Option<(usize, usize, Vec<Vec<VarId>>)> = None;
    let mut best_vars = 0usize;
    for o in &program.outputs {
        if o.role != lang::OutputRole::Declared(lang::Role::Free) || o.entries.is_empty() {
            continue;
        }
        let mut lo = [i64::MAX; 2];
        let mut hi = [i64::MIN; 2];
        for (idx, _) in &o.entries {
            let Some([i, j]) = idx.as_deref() else {
                break;
            };
            lo = [lo[0].min(*i), lo[1].min(*j)];
            hi = [hi[0].max(*i), hi[1].max(*j)];
        }
        if lo[0] > hi[0] || lo[1] > hi[1] {
            continue;
        }
        let (rows, cols) = ((hi[0] - lo[0] + 1) as usize, (hi[1] - lo[1] + 1) as usize);
        if rows.checked_mul(cols) != Some(o.entries.len()) {
            continue;
        }
        let mut sites = vec![Vec::new(); rows * cols];
        let mut count = 0usize;
        for (idx, nodes) in &o.entries {
            let Some([i, j]) = idx.as_deref() else {
                continue;
            };
            let s = (i - lo[0]) as usize * cols + (j - lo[1]) as usize;
            for &n in nodes {
                let node = program.graph.node(n);
                if node.op == lang::Op::Var
                    && let Some(&id) = var_ids.get(node.a as usize)
                {
                    sites[s].push(id);
                    count += 1;
                }
            }
        }
        if count > best_vars {
            best_vars = count;
            best = Some((rows, cols, sites));
        }
    }
    best
}

/// Solve an instance and build the report.
pub fn solve(instance: &Instance, settings: &Settings) -> Result<SolutionReport, Error> {
    solve_with_observer(instance, settings, |_| engine::ObserverAction::Continue)
}

/// [`solve`], reporting each SQP iteration to `observer` (the iteration log).
pub fn solve_with_observer<F>(
    instance: &Instance,
    settings: &Settings,
    observer: F,
) -> Result<SolutionReport, Error>
where
    F: FnMut(&engine::IterationInfo) -> engine::ObserverAction,
{
    let sol = engine::solve_with_observer(&instance.problem, settings, observer)?;
    Ok(solution::report(instance, &sol, settings))
}

/// Counts of one family for a summary.
#[derive(Debug, Clone, PartialEq)]
pub struct FamilyCount {
    /// Name.
    pub name: String,
    /// `measured`, `free`, `fixed`, `data`, `let` or `constraint`.
    pub what: &'static str,
    /// Kind (`angle`, `length`, `point`, ...) or `scalar`/`point` for constraints.
    pub kind: String,
    /// Instances.
    pub instances: usize,
    /// Scalar rows (instances x 1 or 2).
    pub scalars: usize,
}

/// Summary of a model for given parameters: families and problem sizes.
#[derive(Debug, Clone, PartialEq)]
pub struct Summary {
    /// Parameters used.
    pub params: Vec<(String, i64)>,
    /// Per family.
    pub families: Vec<FamilyCount>,
    /// Inline formulation: (unknowns, constraint rows, measured).
    pub inline: (usize, usize, usize),
    /// Lifted formulation: (unknowns, constraint rows, measured).
    pub lifted: (usize, usize, usize),
}

/// Expand a checked model with placeholder data for `params` and count everything.
pub fn summary(checked: &CheckedModel, params: &HashMap<String, i64>) -> Result<Summary, Error> {
    let inputs = Inputs {
        params: params.clone(),
        ..Inputs::default()
    };
    let wrap = |d: Vec<lang::Diagnostic>| lang::Error::Diagnostics {
        file: checked.source.name.clone(),
        diagnostics: d
            .into_iter()
            .map(|x| x.with_source(&checked.source))
            .collect(),
    };
    let inline = lang::expand(checked, &inputs, Formulation::Inline, true).map_err(wrap)?;
    let lifted = lang::expand(checked, &inputs, Formulation::Lifted, true).map_err(wrap)?;
    let counts = |p: &Program| {
        let measured = p
            .vars
            .iter()
            .filter(|v| v.role == VarRole::Measured)
            .count();
        (p.vars.len(), p.num_rows(), measured)
    };
    let mut families = Vec::new();
    for o in &inline.outputs {
        let what = match o.role {
            lang::OutputRole::Declared(r) => r.keyword(),
            lang::OutputRole::Let => "let",
        };
        let rows = o.ty.rows();
        families.push(FamilyCount {
            name: o.name.clone(),
            what,
            kind: kind_name(o.ty).into(),
            instances: o.entries.len(),
            scalars: o.entries.len() * rows,
        });
    }
    for (fi, f) in inline.constraint_families.iter().enumerate() {
        let insts: Vec<_> = inline.instances.iter().filter(|i| i.family == fi).collect();
        families.push(FamilyCount {
            name: f.name.clone(),
            what: if f.inequality {
                "inequality"
            } else {
                "constraint"
            },
            kind: if checked.constraints.get(fi).is_some_and(|c| c.rows == 2) {
                "point".into()
            } else {
                "scalar".into()
            },
            instances: insts.len(),
            scalars: insts.iter().map(|i| i.rows.len()).sum(),
        });
    }
    Ok(Summary {
        params: inline.params.clone(),
        families,
        inline: counts(&inline),
        lifted: counts(&lifted),
    })
}

/// The name of a type's kind.
pub fn kind_name(t: lang::Ty) -> &'static str {
    match t {
        lang::Ty::Scalar(lang::Dim::Angle) => "angle",
        lang::Ty::Scalar(lang::Dim::Length) => "length",
        lang::Ty::Point => "point",
        _ => "scalar",
    }
}
