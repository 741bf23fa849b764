//! The floor: faer alone on the whole grove's Gauss-Newton normal matrix.
//!
//! The matrix is the engine's own (`engine::kkt_system` in the normal form at the start
//! values of the global problem built from `models/grove.lsq`), ordered as the engine orders
//! it (the grid nested dissection of `grove::global::grid_dissection`, the tree variables of
//! each site in turn). On it, faer 0.24 with nothing of olivar around it: the symbolic
//! Cholesky analysis, the numeric `L L^T` in f64 and in f32 (one thread, a factor buffer and
//! scratch allocated once and reused), one solve pair with each factor, and conjugate
//! gradients on the f64 system preconditioned by the fresh f32 factor to a normwise relative
//! residual of 1e-14. Every figure of olivar's own benches (`benches/grove.rs`) is quoted as a
//! multiple of these, measured in the same run.
//!
//! `cargo bench --bench floor` runs 100 x 100 and 300 x 300 with criterion (10 samples) and
//! prints, per size, the factor's size, the CG steps and the peak resident memory of each
//! factorisation (the high-water mark reset before it, so it counts the matrix, the factor and
//! the scratch). `OLIVAR_BENCH_HUGE=1` adds one timed run of each step on an
//! `OLIVAR_BENCH_SIZE` x `OLIVAR_BENCH_SIZE` grove (default 1000), since criterion needs at
//! least 10 samples.
#![allow(clippy::unwrap_used, missing_docs)]

use std::time::{Duration, Instant};

use criterion::{BenchmarkId, Criterion, criterion_group, criterion_main};
use faer::dyn_stack::{MemBuffer, MemStack};
use faer::linalg::cholesky::llt::factor::{LltParams, LltRegularization};
use faer::perm::PermRef;
use faer::sparse::linalg::cholesky::{
    CholeskySymbolicParams, LltRef, SymbolicCholesky, SymmetricOrdering,
    factorize_symbolic_cholesky,
};
use faer::sparse::{SparseColMatRef, SymbolicSparseColMatRef};
use faer::{Conj, MatMut, Par, Side, Spec};
use olivar::engine::{KktForm, VarKind, kkt_system, start_values};
use olivar::grove::dead_reckoning::initial_positions;
use olivar::grove::global::{self, MEASUREMENT_REACH, grid_dissection};
use olivar::grove::synth::{NoiseModel, jittered_grove, noisy_measurements};
use olivar::grove::{VarianceFloor, validate};

/// The normal matrix (upper triangle, compressed columns), its elimination order and the
/// right-hand side of the first Gauss-Newton step.
struct Normal {
    dim: usize,
    col_ptr: Vec<usize>,
    row_idx: Vec<usize>,
    values: Vec<f64>,
    fwd: Vec<usize>,
    inv: Vec<usize>,
    rhs: Vec<f64>,
}

impl Normal {
    /// The `rows x trees` grove's normal matrix, as `benches/grove.rs` builds the grove.
    fn of_grove(rows: usize, trees: usize) -> Self {
        let grove = jittered_grove(rows, trees, 6.0, 4.0, 0.2, 1);
        let mut ms = noisy_measurements(&grove, &NoiseModel::default(), 2).unwrap();
        let corners = grove.corners().unwrap();
        validate(&mut ms, &VarianceFloor::default()).unwrap();
        let init = initial_positions(&ms, &corners);
        let gp = global::build(&ms, &corners, &init).unwrap();
        let sys = kkt_system(&gp.problem, &start_values(&gp.problem), KktForm::Normal).unwrap();
        // The engine's order: the free variables of each site in dissection order (the normal
        // system's unknowns are the free variables in variable order), then any others.
        let mut free_index = vec![usize::MAX; gp.problem.variables().len()];
        let mut nf = 0;
        for (i, v) in gp.problem.variables().iter().enumerate() {
            if matches!(v.kind, VarKind::Free { .. }) {
                free_index[i] = nf;
                nf += 1;
            }
        }
        assert_eq!(
            nf, sys.dim,
            "the normal system's unknowns are the free variables"
        );
        let mut placed = vec![false; nf];
        let mut fwd = Vec::with_capacity(nf);
        for site in grid_dissection(rows, trees, MEASUREMENT_REACH) {
            for v in gp.tree_vars[site] {
                let f = free_index[v.0];
                if f != usize::MAX && !placed[f] {
                    placed[f] = true;
                    fwd.push(f);
                }
            }
        }
        fwd.extend((0..nf).filter(|&f| !placed[f]));
        let mut inv = vec![0; nf];
        for (k, &f) in fwd.iter().enumerate() {
            inv[f] = k;
        }
        // `upper` is column by column, rows ascending within a column.
        let mut col_ptr = vec![0usize; nf + 1];
        let mut row_idx = Vec::with_capacity(sys.upper.len());
        let mut values = Vec::with_capacity(sys.upper.len());
        for &(i, j, v) in &sys.upper {
            col_ptr[j + 1] += 1;
            row_idx.push(i);
            values.push(v);
        }
        for j in 0..nf {
            col_ptr[j + 1] += col_ptr[j];
        }
        Self {
            dim: nf,
            col_ptr,
            row_idx,
            values,
            fwd,
            inv,
            rhs: sys.rhs,
        }
    }

    fn pattern(&self) -> SymbolicSparseColMatRef<'_, usize> {
        SymbolicSparseColMatRef::new_checked(self.dim, self.dim, &self.col_ptr, None, &self.row_idx)
    }

    fn symbolic(&self) -> SymbolicCholesky<usize> {
        factorize_symbolic_cholesky(
            self.pattern(),
            Side::Upper,
            SymmetricOrdering::Custom(PermRef::new_checked(&self.fwd, &self.inv, self.dim)),
            CholeskySymbolicParams::default(),
        )
        .unwrap()
    }

    /// `y = A x` from the upper triangle.
    fn matvec(&self, x: &[f64], y: &mut [f64]) {
        y.fill(0.0);
        for j in 0..self.dim {
            let mut acc = 0.0;
            for p in self.col_ptr[j]..self.col_ptr[j + 1] {
                let (i, v) = (self.row_idx[p], self.values[p]);
                if i == j {
                    acc += v * x[j];
                } else {
                    y[i] += v * x[j];
                    acc += v * x[i];
                }
            }
            y[j] += acc;
        }
    }

    /// `|A|_inf` from the upper triangle.
    fn norm_inf(&self) -> f64 {
        let mut rows = vec![0.0f64; self.dim];
        for j in 0..self.dim {
            for p in self.col_ptr[j]..self.col_ptr[j + 1] {
                let i = self.row_idx[p];
                rows[i] += self.values[p].abs();
                if i != j {
                    rows[j] += self.values[p].abs();
                }
            }
        }
        rows.into_iter().fold(0.0, f64::max)
    }
}

/// A numeric factor in precision `T` with its buffers: allocated once, refilled per call.
struct Factor<T> {
    values: Vec<T>,
    l: Vec<T>,
    factor_mem: MemBuffer,
    solve_mem: MemBuffer,
}

/// The two precisions factored.
trait Real: faer::traits::RealField + Copy {
    fn of(v: f64) -> Self;
}
impl Real for f64 {
    fn of(v: f64) -> Self {
        v
    }
}
impl Real for f32 {
    fn of(v: f64) -> Self {
        v as f32
    }
}

impl<T: Real> Factor<T> {
    fn new(a: &Normal, sym: &SymbolicCholesky<usize>) -> Self {
        let params = Spec::<LltParams, T>::default();
        Self {
            values: a.values.iter().map(|&v| T::of(v)).collect(),
            l: vec![T::of(0.0); sym.len_val()],
            factor_mem: MemBuffer::new(sym.factorize_numeric_llt_scratch::<T>(Par::Seq, params)),
            solve_mem: MemBuffer::new(sym.solve_in_place_scratch::<T>(1, Par::Seq)),
        }
    }

    fn factor(&mut self, a: &Normal, sym: &SymbolicCholesky<usize>) {
        let mat = SparseColMatRef::new(a.pattern(), &self.values);
        sym.factorize_numeric_llt(
            &mut self.l,
            mat,
            Side::Upper,
            LltRegularization {
                dynamic_regularization_delta: T::of(0.0),
                dynamic_regularization_epsilon: T::of(0.0),
            },
            Par::Seq,
            MemStack::new(&mut self.factor_mem),
            Spec::<LltParams, T>::default(),
        )
        .unwrap();
    }

    /// `x <- A^{-1} x` with the factor (the forward and backward triangular solves).
    fn solve(&mut self, sym: &SymbolicCholesky<usize>, x: &mut [T]) {
        let n = x.len();
        LltRef::new(sym, &self.l).solve_in_place_with_conj(
            Conj::No,
            MatMut::from_column_major_slice_mut(x, n, 1),
            Par::Seq,
            MemStack::new(&mut self.solve_mem),
        );
    }
}

fn inf_norm(v: &[f64]) -> f64 {
    v.iter().fold(0.0, |m, x| m.max(x.abs()))
}

/// CG on the f64 system preconditioned by the f32 factor, from `x = M^{-1} b`, to the
/// normwise relative residual `|b - A x|_inf / (|b|_inf + |A|_inf |x|_inf) <= tol`: the
/// number of CG steps (matrix products beyond the first), or `None` past 50.
fn pcg_steps(
    a: &Normal,
    sym: &SymbolicCholesky<usize>,
    f32f: &mut Factor<f32>,
    tol: f64,
) -> Option<usize> {
    let n = a.dim;
    let b = &a.rhs;
    let (bn, an) = (inf_norm(b), a.norm_inf());
    let mut buf = vec![0.0f32; n];
    let mut precondition = |r: &[f64], z: &mut [f64]| {
        for (s, &v) in buf.iter_mut().zip(r) {
            *s = v as f32;
        }
        f32f.solve(sym, &mut buf);
        for (z, &s) in z.iter_mut().zip(&buf) {
            *z = f64::from(s);
        }
    };
    let dot = |u: &[f64], v: &[f64]| u.iter().zip(v).map(|(a, b)| a * b).sum::<f64>();
    let mut x = vec![0.0; n];
    precondition(b, &mut x);
    let mut q = vec![0.0; n];
    a.matvec(&x, &mut q);
    let mut r: Vec<f64> = b.iter().zip(&q).map(|(b, q)| b - q).collect();
    let rel = |r: &[f64], x: &[f64]| inf_norm(r) / (bn + an * inf_norm(x));
    let mut z = vec![0.0; n];
    precondition(&r, &mut z);
    let mut p = z.clone();
    let mut rz = dot(&r, &z);
    for steps in 0..=50 {
        if rel(&r, &x) <= tol {
            return Some(steps);
        }
        a.matvec(&p, &mut q);
        let alpha = rz / dot(&p, &q);
        for i in 0..n {
            x[i] += alpha * p[i];
            r[i] -= alpha * q[i];
        }
        precondition(&r, &mut z);
        let rz_new = dot(&r, &z);
        for i in 0..n {
            p[i] = z[i] + rz_new / rz * p[i];
        }
        rz = rz_new;
    }
    None
}

/// Peak resident memory since the last [`reset_peak`], GiB (Linux; `NaN` elsewhere).
fn peak_gib() -> f64 {
    let read = || -> Option<f64> {
        let status = std::fs::read_to_string("/proc/self/status").ok()?;
        let line = status.lines().find(|l| l.starts_with("VmHWM:"))?;
        let kb: f64 = line.split_whitespace().nth(1)?.parse().ok()?;
        Some(kb / (1024.0 * 1024.0))
    };
    read().unwrap_or(f64::NAN)
}

/// Reset the peak resident memory to the current one (Linux 4.0+: `5` to `clear_refs`).
fn reset_peak() {
    let _ = std::fs::write("/proc/self/clear_refs", "5");
}

/// One pass of every step, timed once, with the peak memory of each factorisation.
fn one_pass(label: &str, a: &Normal) {
    let t = Instant::now();
    let sym = a.symbolic();
    let t_sym = t.elapsed().as_secs_f64();
    reset_peak();
    let mut f64f = Factor::<f64>::new(a, &sym);
    let t = Instant::now();
    f64f.factor(a, &sym);
    let t_f64 = t.elapsed().as_secs_f64();
    let peak_f64 = peak_gib();
    let mut x = a.rhs.clone();
    let t = Instant::now();
    f64f.solve(&sym, &mut x);
    let t_s64 = t.elapsed().as_secs_f64();
    drop(f64f);
    reset_peak();
    let mut f32f = Factor::<f32>::new(a, &sym);
    let t = Instant::now();
    f32f.factor(a, &sym);
    let t_f32 = t.elapsed().as_secs_f64();
    let peak_f32 = peak_gib();
    let mut x32: Vec<f32> = a.rhs.iter().map(|&v| v as f32).collect();
    let t = Instant::now();
    f32f.solve(&sym, &mut x32);
    let t_s32 = t.elapsed().as_secs_f64();
    let steps = pcg_steps(a, &sym, &mut f32f, 1e-14);
    println!(
        "floor/{label}: dim {}, nnz(A) {}, nnz(L) {}; symbolic {t_sym:.3} s, f64 LL^T \
         {t_f64:.3} s (peak {peak_f64:.2} GiB), f32 LL^T {t_f32:.3} s (peak {peak_f32:.2} GiB), \
         solve pair f64 {:.1} ms / f32 {:.1} ms, CG steps to 1e-14 with the f32 factor {}",
        a.dim,
        a.values.len(),
        sym.len_val(),
        t_s64 * 1e3,
        t_s32 * 1e3,
        steps.map_or("> 50".to_string(), |s| s.to_string()),
    );
}

fn floor(c: &mut Criterion) {
    let mut g = c.benchmark_group("floor");
    g.sample_size(10)
        .warm_up_time(Duration::from_secs(1))
        .measurement_time(Duration::from_secs(3));
    for n in [100usize, 300] {
        let label = format!("{n}x{n}");
        let a = Normal::of_grove(n, n);
        one_pass(&label, &a);
        let sym = a.symbolic();
        g.bench_function(BenchmarkId::new("symbolic", &label), |b| {
            b.iter(|| a.symbolic())
        });
        let mut f64f = Factor::<f64>::new(&a, &sym);
        g.bench_function(BenchmarkId::new("llt_f64", &label), |b| {
            b.iter(|| f64f.factor(&a, &sym))
        });
        let mut x = a.rhs.clone();
        g.bench_function(BenchmarkId::new("solve_pair_f64", &label), |b| {
            b.iter(|| {
                x.copy_from_slice(&a.rhs);
                f64f.solve(&sym, &mut x)
            })
        });
        drop(f64f);
        let mut f32f = Factor::<f32>::new(&a, &sym);
        g.bench_function(BenchmarkId::new("llt_f32", &label), |b| {
            b.iter(|| f32f.factor(&a, &sym))
        });
        let mut x32: Vec<f32> = a.rhs.iter().map(|&v| v as f32).collect();
        g.bench_function(BenchmarkId::new("solve_pair_f32", &label), |b| {
            b.iter(|| {
                for (s, &v) in x32.iter_mut().zip(&a.rhs) {
                    *s = v as f32;
                }
                f32f.solve(&sym, &mut x32)
            })
        });
    }
    g.finish();
}

fn maybe_huge(_: &mut Criterion) {
    if std::env::var("OLIVAR_BENCH_HUGE").is_err() {
        return;
    }
    let n = std::env::var("OLIVAR_BENCH_SIZE")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(1000usize);
    let t = Instant::now();
    let a = Normal::of_grove(n, n);
    println!(
        "floor/{n}x{n}: matrix built in {:.1} s (olivar's model path)",
        t.elapsed().as_secs_f64()
    );
    one_pass(&format!("{n}x{n}"), &a);
}

criterion_group!(benches, floor, maybe_huge);
criterion_main!(benches);
