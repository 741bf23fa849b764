//! Test oracle: a small dense Gauss-Newton SQP with finite-difference Jacobians, used to check
//! the grove problems independently of the sparse engine.

use crate::engine::{self, Problem, Settings, Solution, Status, VarKind};
use nalgebra::{DMatrix, DVector};

/// Solve `problem` densely; returns all variable values and the final constraint violation.
pub(crate) fn solve(problem: &Problem, iters: usize) -> (Vec<f64>, f64) {
    let vars = problem.variables();
    let mut x: Vec<f64> = vars
        .iter()
        .map(|v| match v.kind {
            VarKind::Measured { obs, .. } => obs,
            VarKind::Free { init } => init,
            VarKind::Fixed { value } => value,
        })
        .collect();
    let unknown: Vec<usize> = (0..vars.len())
        .filter(|&i| !matches!(vars[i].kind, VarKind::Fixed { .. }))
        .collect();
    let mut col = vec![usize::MAX; vars.len()];
    for (k, &i) in unknown.iter().enumerate() {
        col[i] = k;
    }
    let n = unknown.len();
    let m = problem.num_constraints();
    let eval = |x: &[f64]| -> Vec<f64> {
        problem
            .blocks
            .iter()
            .flat_map(|b| {
                let xs: Vec<f64> = problem.vars_of(b).iter().map(|v| x[v.0]).collect();
                let mut out = vec![0.0; b.block.residuals()];
                b.block.eval_f64(&xs, &mut out);
                out
            })
            .collect()
    };
    let mut viol = f64::INFINITY;
    for _ in 0..iters {
        let c = eval(&x);
        viol = c.iter().fold(0.0, |a: f64, v| a.max(v.abs()));
        let mut kkt = DMatrix::<f64>::zeros(n + m, n + m);
        let mut rhs = DVector::<f64>::zeros(n + m);
        for (k, &i) in unknown.iter().enumerate() {
            if let VarKind::Measured { obs, var } = vars[i].kind {
                kkt[(k, k)] = 1.0 / var;
                rhs[k] = -(x[i] - obs) / var;
            }
        }
        let mut row = 0;
        for b in &problem.blocks {
            let r = b.block.residuals();
            let xs: Vec<f64> = problem.vars_of(b).iter().map(|v| x[v.0]).collect();
            for (a, v) in problem.vars_of(b).iter().enumerate() {
                let k = col[v.0];
                if k == usize::MAX {
                    continue;
                }
                let h = 1e-7 * (1.0 + xs[a].abs());
                let (mut xp, mut xm) = (xs.clone(), xs.clone());
                xp[a] += h;
                xm[a] -= h;
                let (mut op, mut om) = (vec![0.0; r], vec![0.0; r]);
                b.block.eval_f64(&xp, &mut op);
                b.block.eval_f64(&xm, &mut om);
                for t in 0..r {
                    let d = (op[t] - om[t]) / (2.0 * h);
                    kkt[(n + row + t, k)] = d;
                    kkt[(k, n + row + t)] = d;
                }
            }
            row += r;
        }
        for t in 0..m {
            rhs[n + t] = -c[t];
        }
        let Some(sol) = kkt.lu().solve(&rhs) else {
            break;
        };
        let step = sol.rows(0, n).amax();
        for (k, &i) in unknown.iter().enumerate() {
            x[i] += sol[k];
        }
        if step < 1e-13 && viol < 1e-12 {
            break;
        }
    }
    let c = eval(&x);
    viol = viol.min(c.iter().fold(0.0, |a: f64, v| a.max(v.abs())));
    (x, viol)
}

/// The oracle as a [`super::corridor::SolveFn`]-compatible solver (no statistics).
pub(crate) fn solver(problem: &Problem, _: &Settings) -> Result<Solution, engine::Error> {
    let (values, viol) = solve(problem, 60);
    let vars = problem.variables();
    let corrections = values
        .iter()
        .zip(vars)
        .map(|(x, v)| match v.kind {
            VarKind::Measured { obs, .. } => x - obs,
            VarKind::Free { init } => x - init,
            VarKind::Fixed { .. } => 0.0,
        })
        .collect();
    let objective = values
        .iter()
        .zip(vars)
        .map(|(x, v)| match v.kind {
            VarKind::Measured { obs, var } => (x - obs) * (x - obs) / var,
            _ => 0.0,
        })
        .sum();
    let mut block_offsets = vec![0];
    for b in &problem.blocks {
        let last = block_offsets[block_offsets.len() - 1];
        block_offsets.push(last + b.block.residuals());
    }
    Ok(Solution {
        status: if viol < 1e-9 {
            Status::Converged
        } else {
            Status::MaxIterations
        },
        values,
        corrections,
        objective,
        iterations: 0,
        constraint_violation: viol,
        stationarity: 0.0,
        statistics: None,
        multipliers: vec![0.0; problem.num_constraints()],
        block_offsets,
        timings: Default::default(),
        optimal: viol < 1e-9,
        dependent: vec![],
        linearization: None,
        inequalities: Vec::new(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::grove::corridor::{self, Formulation};
    use crate::grove::synth::{NoiseModel, exact_measurements, jittered_grove, noisy_measurements};
    use crate::grove::types::{Point, TreeId};
    use crate::grove::{AdjustSettings, Method, adjust::adjust_with};

    fn rows(g: &crate::grove::Grove, row: usize) -> Vec<Point> {
        (0..g.trees_per_row)
            .map(|pos| g.tree(TreeId { row, pos }).unwrap().pos)
            .collect()
    }

    #[test]
    fn lifted_and_inline_corridors_agree_and_close() {
        let g = jittered_grove(2, 8, 6.0, 4.0, 0.3, 5);
        let noise = NoiseModel::default();
        let ms = noisy_measurements(&g, &noise, 11).unwrap();
        let c = &ms.corridors[0];
        let (p, q) = (rows(&g, 0), rows(&g, 1));
        let s = Settings::default();
        let hl = corridor::horizontal(c, p[0], p[7], Formulation::Lifted).unwrap();
        let hi = corridor::horizontal(c, p[0], p[7], Formulation::Inline).unwrap();
        let a = hl.solve_with(&solver, &s).unwrap();
        let b = hi.solve_with(&solver, &s).unwrap();
        assert!(a.solution.converged() && b.solution.converged());
        for (x, y) in a.p.iter().zip(&b.p) {
            assert!((x[0] - y[0]).abs() < 1e-6 && (x[1] - y[1]).abs() < 1e-6);
        }
        assert!((a.p[7][0] - p[7][0]).abs() < 1e-9 && (a.p[7][1] - p[7][1]).abs() < 1e-9);
        let known = [p[0], q[0], p[7], q[7]];
        let vl = corridor::vertical(c, known, Formulation::Lifted).unwrap();
        let vi = corridor::vertical(c, known, Formulation::Inline).unwrap();
        let a = vl.solve_with(&solver, &s).unwrap();
        let b = vi.solve_with(&solver, &s).unwrap();
        assert!(a.solution.converged() && b.solution.converged());
        for (x, y) in a.q.iter().zip(&b.q) {
            assert!((x[0] - y[0]).abs() < 1e-6 && (x[1] - y[1]).abs() < 1e-6);
        }
        // The chained corrected right row closes on the known q_N.
        assert!((a.q[7][0] - q[7][0]).abs() < 1e-9);
        // Noise was moderate: the adjusted rows are near the truth.
        for (x, y) in a.p.iter().zip(&p) {
            assert!((x[0] - y[0]).hypot(x[1] - y[1]) < 0.1);
        }
    }

    #[test]
    fn exact_groves_map_back_to_truth_with_both_methods() {
        for (r, t, seed) in [(3, 5, 1), (4, 3, 2), (2, 2, 3)] {
            let mut g = jittered_grove(r, t, 6.0, 4.0, 0.3, seed);
            if r * t > 6 {
                g.trees[t + 1].missing = true;
            }
            let ms = exact_measurements(&g, 1e-6, 1e-4, 10).unwrap();
            let settings = AdjustSettings {
                method: Method::Both,
                ..AdjustSettings::default()
            };
            let out = adjust_with(&ms, &g.corners().unwrap(), &settings, &solver).unwrap();
            for res in [out.global.unwrap(), out.two_stage.unwrap()] {
                for (mt, tt) in res.map.trees.iter().zip(&g.trees) {
                    let e = (mt.pos[0] - tt.pos[0]).hypot(mt.pos[1] - tt.pos[1]);
                    assert!(e < 1e-9, "{r}x{t} {:?} {:?}: {e}", res.method, mt.id);
                    assert_eq!(mt.fictitious, tt.missing);
                }
            }
        }
    }
}
