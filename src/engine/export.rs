//! The Gauss-Newton KKT system of a problem at a point, as plain data (for Matrix Market files).
//!
//! [`kkt_system`] assembles, at given variable values, the same matrix the solver factors
//! (see [`super::kkt`]) in one of three forms, its right-hand side (the Newton-KKT step's)
//! and a name for every unknown, so that other solvers can be timed on exactly olivar's
//! systems. The full form is the textbook `[[W, J^T], [J, 0]]` (the solver's own
//! augmentation `rho J^T J` is left out). Inequalities are not part of these systems.

use super::kkt::{Form, Kkt, Role, Structure};
use super::solver::validate;
use super::{Error, Problem, VarKind};

/// Which KKT form to assemble.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum KktForm {
    /// `[[W, 0, J_m^T], [0, 0, J_f^T], [J_m, J_f, 0]]` in (measured, free, multipliers).
    Full,
    /// The measured block eliminated: `[[0, J_f^T], [J_f, -J_m V J_m^T]]` in (free,
    /// multipliers).
    Reduced,
    /// The multipliers eliminated as well: `S = J_f^T (J_m V J_m^T)^{-1} J_f` in the free
    /// variables (positive definite; needs small groups of rows sharing measured variables).
    Normal,
}

/// What one unknown of a [`KktSystem`] is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum UnknownKind {
    /// The correction of a measured variable.
    Measured,
    /// The step of a free variable.
    Free,
    /// The multiplier of a constraint row.
    Multiplier,
}

/// One unknown (row and column) of a [`KktSystem`].
#[derive(Debug, Clone, PartialEq)]
pub struct Unknown {
    /// Its kind.
    pub kind: UnknownKind,
    /// The variable's name, or the constraint block's name for a multiplier.
    pub name: String,
    /// For a multiplier, the row within its block (0-based); 0 otherwise.
    pub row: usize,
}

/// A symmetric KKT system `K u = rhs` assembled at a point.
#[derive(Debug, Clone, PartialEq)]
pub struct KktSystem {
    /// The form.
    pub form: KktForm,
    /// Dimension of `K`.
    pub dim: usize,
    /// The upper triangle of `K`: `(row, col, value)` with `row <= col`, 0-based, column by
    /// column, each position once, exact zeros left out.
    pub upper: Vec<(usize, usize, f64)>,
    /// The right-hand side: the Newton-KKT step from this point solves `K u = rhs`.
    pub rhs: Vec<f64>,
    /// What each unknown is, in order.
    pub unknowns: Vec<Unknown>,
    /// Largest constraint residual `|c|_inf` at the point (in the rows' own units).
    pub constraint_violation: f64,
}

/// The Gauss-Newton KKT system of `problem` at `values` (one per variable, measured ones at
/// their current, corrected value) in `form`.
///
/// Errors: a malformed problem (as [`super::solve`] reports it), `values` of the wrong length
/// or not finite, a constraint that is not finite at `values`, and for
/// [`KktForm::Normal`] a problem that form does not apply to or rows that are dependent in
/// their measured variables at this point.
pub fn kkt_system(problem: &Problem, values: &[f64], form: KktForm) -> Result<KktSystem, Error> {
    validate(problem, super::Settings::default().feasibility_tol)?;
    if values.len() != problem.vars.len() {
        return Err(Error::Factorization(format!(
            "KKT export: {} values given for {} variables",
            values.len(),
            problem.vars.len()
        )));
    }
    if let Some((i, v)) = values.iter().enumerate().find(|(_, v)| !v.is_finite()) {
        return Err(Error::NonFiniteValue {
            name: problem.vars[i].name.to_string(),
            index: i,
            value: *v,
        });
    }
    let s = Structure::new(problem);
    let mut jac = vec![0.0; s.jac_ptr[s.num_blocks()]];
    let mut c = vec![0.0; s.num_rows()];
    for (bi, b) in problem.blocks.iter().enumerate() {
        let xb: Vec<f64> = problem.vars_of(b).iter().map(|v| values[v.0]).collect();
        let rows = s.row_ptr[bi]..s.row_ptr[bi + 1];
        b.block.jacobian(
            &xb,
            &mut c[rows],
            &mut jac[s.jac_ptr[bi]..s.jac_ptr[bi + 1]],
        );
        let bad = c[s.row_ptr[bi]..s.row_ptr[bi + 1]]
            .iter()
            .chain(&jac[s.jac_ptr[bi]..s.jac_ptr[bi + 1]])
            .any(|v| !v.is_finite());
        if bad {
            return Err(Error::Factorization(format!(
                "KKT export: block `{}` is not finite at the given values",
                b.name
            )));
        }
    }
    let r: Vec<f64> = s
        .measured
        .iter()
        .zip(&s.obs)
        .map(|(&v, z)| values[v as usize] - z)
        .collect();
    let inner = match form {
        KktForm::Full => Form::Full { hessian: false },
        KktForm::Reduced => Form::Reduced,
        KktForm::Normal => Form::Normal,
    };
    let mut kkt = Kkt::new(&s, inner)?;
    kkt.fill_with_rho(&s, &jac, None, Some(0.0))?;
    let rhs = kkt.rhs(&s, &jac, &r, &c);
    let upper: Vec<(usize, usize, f64)> = kkt
        .sys
        .upper_entries()
        .into_iter()
        .filter(|e| e.2 != 0.0)
        .collect();
    let name = |v: u32| problem.vars[v as usize].name.to_string();
    let var = |kind, v: u32| Unknown {
        kind,
        name: name(v),
        row: 0,
    };
    let mut unknowns = Vec::with_capacity(kkt.sys.dim());
    if inner == (Form::Full { hessian: false }) {
        unknowns.extend(s.measured.iter().map(|&v| var(UnknownKind::Measured, v)));
    }
    unknowns.extend(s.free.iter().map(|&v| var(UnknownKind::Free, v)));
    if inner != Form::Normal {
        for (bi, b) in problem.blocks.iter().enumerate() {
            for row in 0..(s.row_ptr[bi + 1] - s.row_ptr[bi]) {
                unknowns.push(Unknown {
                    kind: UnknownKind::Multiplier,
                    name: b.name.to_string(),
                    row,
                });
            }
        }
    }
    debug_assert_eq!(unknowns.len(), kkt.sys.dim());
    // Keep the roles' meaning checked against the problem's kinds.
    debug_assert!(s.roles.iter().zip(&problem.vars).all(|(r, v)| matches!(
        (r, &v.kind),
        (Role::Measured(_), VarKind::Measured { .. })
            | (Role::Free(_), VarKind::Free { .. })
            | (Role::Fixed, VarKind::Fixed { .. })
    )));
    Ok(KktSystem {
        form,
        dim: kkt.sys.dim(),
        upper,
        rhs,
        unknowns,
        constraint_violation: c.iter().fold(0.0f64, |m, v| m.max(v.abs())),
    })
}

/// The values a problem starts from: observations, initial guesses and fixed values.
pub fn start_values(problem: &Problem) -> Vec<f64> {
    problem
        .vars
        .iter()
        .map(|v| match v.kind {
            VarKind::Measured { obs, .. } => obs,
            VarKind::Free { init } => init,
            VarKind::Fixed { value } => value,
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::engine::{Block, Settings, solve};
    use num_dual::DualNum;

    /// `a + b - c = 0` and `a * f - 2 = 0`: measured a, b, c; free f.
    struct Tri;
    impl Block for Tri {
        fn residuals(&self) -> usize {
            2
        }
        fn eval<D: DualNum<Primitive = f64> + Copy>(&self, x: &[D], out: &mut [D]) {
            out[0] = x[0] + x[1] - x[2];
            out[1] = x[0] * x[3] - 2.0;
        }
    }

    fn problem() -> Problem {
        let mut p = Problem::new();
        let a = p.measured("a", 1.0, 0.5);
        let b = p.measured("b", 2.0, 1.0);
        let c = p.measured("c", 3.5, 2.0);
        let f = p.free("f", 1.5);
        let g = p.measured("g", 0.3, 1.0);
        let h = p.fixed("h", 0.3);
        p.add_block("tri", &[a, b, c, f], Tri).unwrap();
        p.add_block("tri2", &[g, b, c, h], Tri).unwrap();
        p
    }

    fn dense(sys: &KktSystem) -> Vec<Vec<f64>> {
        let mut d = vec![vec![0.0; sys.dim]; sys.dim];
        for &(i, j, v) in &sys.upper {
            assert!(i <= j);
            d[i][j] = v;
            d[j][i] = v;
        }
        d
    }

    fn mul(d: &[Vec<f64>], u: &[f64]) -> Vec<f64> {
        d.iter()
            .map(|row| row.iter().zip(u).map(|(a, b)| a * b).sum())
            .collect()
    }

    /// At the solution the Newton step is zero: `K [0; lambda] = rhs` in the full and the
    /// reduced form, with the solver's own multipliers.
    #[test]
    fn exported_system_at_the_solution_is_satisfied_by_the_multipliers() {
        let p = problem();
        let sol = solve(&p, &Settings::default()).unwrap();
        assert!(sol.converged());
        let lambda = sol.all_multipliers();
        for form in [KktForm::Full, KktForm::Reduced] {
            let sys = kkt_system(&p, &sol.values, form).unwrap();
            assert!(sys.constraint_violation < 1e-10);
            let nv = sys.dim - lambda.len();
            let mut u = vec![0.0; nv];
            u.extend_from_slice(lambda);
            let ku = mul(&dense(&sys), &u);
            for (a, b) in ku.iter().zip(&sys.rhs) {
                assert!((a - b).abs() < 1e-8, "{form:?}: {ku:?} vs {:?}", sys.rhs);
            }
            assert_eq!(sys.unknowns.len(), sys.dim);
            assert_eq!(sys.unknowns[nv].kind, UnknownKind::Multiplier);
            assert_eq!(sys.unknowns[nv].name, "tri");
        }
        // Full form layout: measured a, b, c, g, then free f; W on the diagonal.
        let sys = kkt_system(&p, &start_values(&p), KktForm::Full).unwrap();
        assert_eq!(sys.dim, 5 + 4);
        let names: Vec<&str> = sys.unknowns[..5].iter().map(|u| u.name.as_str()).collect();
        assert_eq!(names, ["a", "b", "c", "g", "f"]);
        let d = dense(&sys);
        assert_eq!(d[0][0], 2.0);
        assert_eq!(d[2][2], 0.5);
        assert_eq!(d[4][4], 0.0);
        // At the start the measured corrections are zero: rhs = [0; 0; -c].
        assert!(sys.rhs[..5].iter().all(|v| *v == 0.0));
        assert_eq!(sys.rhs[5], -(1.0 + 2.0 - 3.5));
    }

    /// The full form's step from the start equals the solver's first Gauss-Newton step
    /// direction through the reduced form (same unknowns, eliminated).
    #[test]
    fn full_and_reduced_forms_give_the_same_step() {
        let p = problem();
        let x0 = start_values(&p);
        let full = kkt_system(&p, &x0, KktForm::Full).unwrap();
        let red = kkt_system(&p, &x0, KktForm::Reduced).unwrap();
        let uf = crate::engine::DenseLu::factor(&col_major(&dense(&full)), full.dim)
            .and_then(|lu| lu.solve(&full.rhs))
            .unwrap();
        let ur = crate::engine::DenseLu::factor(&col_major(&dense(&red)), red.dim)
            .and_then(|lu| lu.solve(&red.rhs))
            .unwrap();
        // Reduced unknowns (f, lambda) are the full ones after the 4 measured.
        for (a, b) in ur.iter().zip(&uf[4..]) {
            assert!((a - b).abs() < 1e-12, "{ur:?} vs {uf:?}");
        }
    }

    fn col_major(d: &[Vec<f64>]) -> Vec<f64> {
        let n = d.len();
        let mut out = vec![0.0; n * n];
        for (i, row) in d.iter().enumerate() {
            for (j, v) in row.iter().enumerate() {
                out[j * n + i] = *v;
            }
        }
        out
    }

    #[test]
    fn wrong_length_or_non_finite_values_are_errors() {
        let p = problem();
        assert!(kkt_system(&p, &[1.0], KktForm::Full).is_err());
        let mut x = start_values(&p);
        x[3] = f64::NAN;
        let e = kkt_system(&p, &x, KktForm::Full).unwrap_err();
        assert!(e.to_string().contains("`f`"), "{e}");
    }
}
