//! Compiled constraint instances: a flat, slot-indexed instruction tape per instance,
//! evaluated for any engine scalar (f64 or dual numbers). Instances with the same structure
//! (e.g. every `basic[n]` of the lifted formulation) share one tape.
//!
//! First-order duals (Jacobians) take a reverse-mode f64 path ([`Tape::run`]), hyper-duals
//! (exact Hessians) propagate through cached f64 second partials ([`SecondOrder`]); other
//! scalars interpret the tape directly.

use std::any::{Any, TypeId};
use std::cell::RefCell;
use std::collections::HashMap;
use std::sync::Arc;

use nalgebra::SVector;
use num_dual::{Derivative, DualNum, DualSVec64, HyperDual64};

use crate::engine::{Block, func};
use crate::lang::{Graph, Op, is_binary, wrap_offset};

/// One instruction: its result goes to the next free slot.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub(crate) struct Ins {
    op: Op,
    a: u32,
    b: u32,
    /// Bits of the constant for `Op::Const`.
    c: u64,
}

/// A compiled residual function: slots `0..inputs` are the block's variables, slot
/// `inputs + k` is the result of instruction `k`.
#[derive(Debug, Clone, PartialEq, Eq, Hash)]
pub(crate) struct Tape {
    inputs: usize,
    code: Vec<Ins>,
    outputs: Vec<u32>,
}

impl Tape {
    /// Number of instructions.
    pub(crate) fn len(&self) -> usize {
        self.code.len()
    }

    /// Evaluate with any scalar type. Small tapes use stack buffers (no allocation).
    ///
    /// First-order dual numbers (the engine's Jacobians: `D::NDERIV == 1`) take
    /// [`Tape::run_first_order`]; f64 and higher-order duals (exact Hessians) interpret the
    /// tape over `D` directly.
    #[inline]
    pub(crate) fn run<D: DualNum<Primitive = f64> + Copy>(&self, x: &[D], out: &mut [D]) {
        let slots = self.inputs + self.code.len();
        if D::NDERIV == 1 {
            if slots <= 8 {
                self.run_first_order::<D, 8>(x, out);
            } else if slots <= 16 {
                self.run_first_order::<D, 16>(x, out);
            } else if slots <= 24 {
                self.run_first_order::<D, 24>(x, out);
            } else if slots <= 32 {
                self.run_first_order::<D, 32>(x, out);
            } else if slots <= 64 {
                self.run_first_order::<D, 64>(x, out);
            } else {
                let mut s = vec![[0.0; 4]; slots];
                self.first_order_in(x, &mut s, out);
            }
        } else if slots <= 16 {
            let mut r = [D::from(0.0); 16];
            self.run_in(x, &mut r, out);
        } else if slots <= 32 {
            let mut r = [D::from(0.0); 32];
            self.run_in(x, &mut r, out);
        } else {
            let mut r = vec![D::from(0.0); slots];
            self.run_in(x, &mut r, out);
        }
    }

    #[inline]
    fn run_first_order<D: DualNum<Primitive = f64> + Copy, const S: usize>(
        &self,
        x: &[D],
        out: &mut [D],
    ) {
        let mut s = [[0.0; 4]; S];
        self.first_order_in(x, &mut s, out);
    }

    /// Reverse-mode evaluation for first-order duals: one f64 forward pass storing each
    /// instruction's value and local partials, then per output one f64 adjoint sweep, and the
    /// output assembled as `f(x.re) + sum_i (df/dx_i) (x_i - x_i.re)`, which is exact for
    /// first-order dual numbers (their infinitesimal parts multiply to zero). This costs a
    /// few f64 operations per instruction plus one dual multiply-add per input, instead of a
    /// dual operation (arity + 1 floats) per instruction.
    ///
    /// Scratch row `s[slot]` = `[value, d/da, d/db, adjoint]`.
    #[inline]
    fn first_order_in<D: DualNum<Primitive = f64> + Copy>(
        &self,
        x: &[D],
        s: &mut [[f64; 4]],
        out: &mut [D],
    ) {
        let n = self.inputs;
        for (si, xi) in s.iter_mut().zip(&x[..n]) {
            si[0] = xi.re();
        }
        // dir(angle) and rot(angle, v) take sin and cos of one argument: compute them once.
        let mut memo = None;
        for (k, ins) in self.code.iter().enumerate() {
            let a = s[ins.a as usize][0];
            let b = s[ins.b as usize][0];
            let (v, da, db) = match ins.op {
                Op::Const => (f64::from_bits(ins.c), 0.0, 0.0),
                Op::Var => (a, 1.0, 0.0),
                Op::Add => (a + b, 1.0, 1.0),
                Op::Sub => (a - b, 1.0, -1.0),
                Op::Mul => (a * b, b, a),
                Op::Div => {
                    let v = a / b;
                    (v, 1.0 / b, -v / b)
                }
                Op::Neg => (-a, -1.0, 0.0),
                Op::Sin => {
                    let (sn, cs) = sin_cos(&mut memo, a);
                    (sn, cs, 0.0)
                }
                Op::Cos => {
                    let (sn, cs) = sin_cos(&mut memo, a);
                    (cs, -sn, 0.0)
                }
                Op::Tan => {
                    let v = a.tan();
                    (v, 1.0 + v * v, 0.0)
                }
                Op::Atan2 => {
                    // atan2(y = a, x = b): exact partials, finite at right angles.
                    let r2 = a * a + b * b;
                    (a.atan2(b), b / r2, -a / r2)
                }
                Op::Sqrt => {
                    let v = a.sqrt();
                    (v, 0.5 / v, 0.0)
                }
                Op::Hypot => {
                    let v = (a * a + b * b).sqrt();
                    (v, a / v, b / v)
                }
                Op::Wrap => (a - wrap_offset(a), 1.0, 0.0),
            };
            s[n + k] = [v, da, db, 0.0];
        }
        for (o, &slot) in out.iter_mut().zip(&self.outputs) {
            let slot = slot as usize;
            for si in s[..=slot].iter_mut() {
                si[3] = 0.0;
            }
            s[slot][3] = 1.0;
            // Instructions after the output's slot cannot feed it.
            let last = if slot >= n { slot - n + 1 } else { 0 };
            for k in (0..last).rev() {
                let g = s[n + k][3];
                if g == 0.0 {
                    continue;
                }
                let ins = self.code[k];
                let [_, da, db, _] = s[n + k];
                s[ins.a as usize][3] += g * da;
                if is_binary(ins.op) {
                    s[ins.b as usize][3] += g * db;
                }
            }
            let v = s[slot][0];
            // The engine's static duals: sum the derivative vectors in place.
            let done = compose_static::<D, 1>(x, s, v, o)
                || compose_static::<D, 2>(x, s, v, o)
                || compose_static::<D, 3>(x, s, v, o)
                || compose_static::<D, 4>(x, s, v, o)
                || compose_static::<D, 5>(x, s, v, o)
                || compose_static::<D, 6>(x, s, v, o)
                || compose_static::<D, 7>(x, s, v, o)
                || compose_static::<D, 8>(x, s, v, o)
                || compose_static::<D, 16>(x, s, v, o);
            if !done {
                let mut acc = D::from(v);
                for (si, xi) in s[..n].iter().zip(&x[..n]) {
                    if si[3] != 0.0 {
                        acc += (*xi - xi.re()) * si[3];
                    }
                }
                *o = acc;
            }
        }
    }

    #[inline]
    fn run_in<D: DualNum<Primitive = f64> + Copy>(&self, x: &[D], r: &mut [D], out: &mut [D]) {
        let n = self.inputs;
        r[..n].copy_from_slice(&x[..n]);
        for (k, ins) in self.code.iter().enumerate() {
            let a = r[ins.a as usize];
            let v = match ins.op {
                Op::Const => D::from(f64::from_bits(ins.c)),
                Op::Var => a,
                Op::Add => a + r[ins.b as usize],
                Op::Sub => a - r[ins.b as usize],
                Op::Mul => a * r[ins.b as usize],
                Op::Div => a / r[ins.b as usize],
                Op::Neg => -a,
                Op::Sin => a.sin(),
                Op::Cos => a.cos(),
                Op::Tan => a.tan(),
                Op::Atan2 => func::atan2(a, r[ins.b as usize]),
                Op::Sqrt => a.sqrt(),
                Op::Hypot => {
                    let b = r[ins.b as usize];
                    (a * a + b * b).sqrt()
                }
                Op::Wrap => a - wrap_offset(a.re()),
            };
            r[n + k] = v;
        }
        for (o, &s) in out.iter_mut().zip(&self.outputs) {
            *o = r[s as usize];
        }
    }
}

/// `(sin a, cos a)`, reusing the last result when `a` is bit-identical.
#[inline]
fn sin_cos(memo: &mut Option<(u64, f64, f64)>, a: f64) -> (f64, f64) {
    match *memo {
        Some((bits, sn, cs)) if bits == a.to_bits() => (sn, cs),
        _ => {
            let (sn, cs) = a.sin_cos();
            *memo = Some((a.to_bits(), sn, cs));
            (sn, cs)
        }
    }
}

/// When `D` is `DualSVec64<N>`: `o = v + sum_i adj_i eps(x_i)` with the adjoints in
/// `s[i][3]`, summing the derivative vectors directly (no dual arithmetic). Returns false
/// for any other type (the check is on types, so it folds away when monomorphised).
#[inline]
fn compose_static<D: Copy + 'static, const N: usize>(
    x: &[D],
    s: &[[f64; 4]],
    v: f64,
    o: &mut D,
) -> bool {
    if TypeId::of::<D>() != TypeId::of::<DualSVec64<N>>() {
        return false;
    }
    let mut acc = SVector::<f64, N>::zeros();
    let mut any = false;
    for (xi, si) in x.iter().zip(s) {
        if si[3] == 0.0 {
            continue;
        }
        let Some(d) = (xi as &dyn Any).downcast_ref::<DualSVec64<N>>() else {
            return false;
        };
        if let Some(e) = &d.eps.0 {
            acc.axpy(si[3], e, 1.0);
            any = true;
        }
    }
    let eps = if any {
        Derivative::some(acc)
    } else {
        Derivative::none()
    };
    match (o as &mut dyn Any).downcast_mut::<DualSVec64<N>>() {
        Some(h) => {
            *h = DualSVec64::new(v, eps);
            true
        }
        None => false,
    }
}

/// A constraint block evaluating a shared tape.
#[derive(Debug, Clone)]
pub struct TapeBlock {
    tape: Arc<Tape>,
}

impl Block for TapeBlock {
    fn residuals(&self) -> usize {
        self.tape.outputs.len()
    }

    fn eval<D: DualNum<Primitive = f64> + Copy>(&self, x: &[D], out: &mut [D]) {
        if TypeId::of::<D>() == TypeId::of::<HyperDual64>() {
            SECOND_ORDER.with(|c| c.borrow_mut().run(&self.tape, x, out));
        } else {
            self.tape.run(x, out);
        }
    }
}

thread_local! {
    static SECOND_ORDER: RefCell<SecondOrder> = RefCell::new(SecondOrder::default());
}

/// Hyper-dual evaluation (the engine's exact Hessians) from cached f64 partials.
///
/// The engine evaluates a block once per pair of its variables at the same point. The first
/// call stores every instruction's value and first and second local partials (the only
/// transcendental work); each call then propagates the three infinitesimal parts with the
/// second-order chain rule, `e12 = f_a a12 + f_b b12 + f_aa a1 a2 + f_ab (a1 b2 + b1 a2) +
/// f_bb b1 b2`, skipping instructions whose operands carry none. The cache (one per thread)
/// holds the tape by `Arc` and the inputs' real parts bit for bit, so a hit is always exact.
#[derive(Default)]
struct SecondOrder {
    tape: Option<Arc<Tape>>,
    x: Vec<f64>,
    /// Per slot: value, f_a, f_b, f_aa, f_ab, f_bb.
    p: Vec<[f64; 6]>,
    /// Per slot: eps1, eps2, eps1eps2 parts.
    e: Vec<[f64; 3]>,
}

fn hyper<D: 'static>(d: &D) -> Option<&HyperDual64> {
    (d as &dyn Any).downcast_ref::<HyperDual64>()
}

impl SecondOrder {
    fn run<D: DualNum<Primitive = f64> + Copy>(
        &mut self,
        tape: &Arc<Tape>,
        x: &[D],
        out: &mut [D],
    ) {
        let n = tape.inputs;
        let slots = n + tape.code.len();
        let hit = self.tape.as_ref().is_some_and(|t| Arc::ptr_eq(t, tape))
            && self.x.len() == n
            && self
                .x
                .iter()
                .zip(x)
                .all(|(a, b)| a.to_bits() == b.re().to_bits());
        if !hit {
            self.tape = Some(tape.clone());
            self.x.clear();
            self.x.extend(x[..n].iter().map(|v| v.re()));
            self.p.clear();
            self.p.resize(slots, [0.0; 6]);
            for (pi, xi) in self.p.iter_mut().zip(&self.x) {
                pi[0] = *xi;
            }
            for (k, ins) in tape.code.iter().enumerate() {
                self.p[n + k] =
                    second_partials(ins, self.p[ins.a as usize][0], self.p[ins.b as usize][0]);
            }
        }
        self.e.clear();
        self.e.resize(slots, [0.0; 3]);
        for (ei, xi) in self.e.iter_mut().zip(&x[..n]) {
            match hyper(xi) {
                Some(h) => *ei = [h.eps1, h.eps2, h.eps1eps2],
                // Not reached: the caller checked the type.
                None => return tape.run(x, out),
            }
        }
        for (k, ins) in tape.code.iter().enumerate() {
            let a = self.e[ins.a as usize];
            let b = if is_binary(ins.op) {
                self.e[ins.b as usize]
            } else {
                [0.0; 3]
            };
            if a == [0.0; 3] && b == [0.0; 3] {
                continue;
            }
            let [_, fa, fb, faa, fab, fbb] = self.p[n + k];
            self.e[n + k] = [
                fa * a[0] + fb * b[0],
                fa * a[1] + fb * b[1],
                fa * a[2]
                    + fb * b[2]
                    + faa * a[0] * a[1]
                    + fab * (a[0] * b[1] + b[0] * a[1])
                    + fbb * b[0] * b[1],
            ];
        }
        for (o, &slot) in out.iter_mut().zip(&tape.outputs) {
            let slot = slot as usize;
            let [e1, e2, e12] = self.e[slot];
            if let Some(h) = (o as &mut dyn Any).downcast_mut::<HyperDual64>() {
                *h = HyperDual64::new(self.p[slot][0], e1, e2, e12);
            }
        }
    }
}

/// Value and first and second partials `[v, f_a, f_b, f_aa, f_ab, f_bb]` of one instruction.
fn second_partials(ins: &Ins, a: f64, b: f64) -> [f64; 6] {
    match ins.op {
        Op::Const => [f64::from_bits(ins.c), 0.0, 0.0, 0.0, 0.0, 0.0],
        Op::Var => [a, 1.0, 0.0, 0.0, 0.0, 0.0],
        Op::Add => [a + b, 1.0, 1.0, 0.0, 0.0, 0.0],
        Op::Sub => [a - b, 1.0, -1.0, 0.0, 0.0, 0.0],
        Op::Mul => [a * b, b, a, 0.0, 1.0, 0.0],
        Op::Div => {
            let (v, r) = (a / b, 1.0 / b);
            [v, r, -v * r, 0.0, -r * r, 2.0 * v * r * r]
        }
        Op::Neg => [-a, -1.0, 0.0, 0.0, 0.0, 0.0],
        Op::Sin => {
            let (sn, cs) = a.sin_cos();
            [sn, cs, 0.0, -sn, 0.0, 0.0]
        }
        Op::Cos => {
            let (sn, cs) = a.sin_cos();
            [cs, -sn, 0.0, -cs, 0.0, 0.0]
        }
        Op::Tan => {
            let v = a.tan();
            let d = 1.0 + v * v;
            [v, d, 0.0, 2.0 * v * d, 0.0, 0.0]
        }
        Op::Atan2 => {
            // atan2(y = a, x = b).
            let r2 = a * a + b * b;
            let r4 = r2 * r2;
            [
                a.atan2(b),
                b / r2,
                -a / r2,
                -2.0 * a * b / r4,
                (a * a - b * b) / r4,
                2.0 * a * b / r4,
            ]
        }
        Op::Sqrt => {
            let v = a.sqrt();
            [v, 0.5 / v, 0.0, -0.25 / (v * v * v), 0.0, 0.0]
        }
        Op::Hypot => {
            let v = (a * a + b * b).sqrt();
            let v3 = v * v * v;
            [v, a / v, b / v, b * b / v3, -a * b / v3, a * a / v3]
        }
        Op::Wrap => [a - wrap_offset(a), 1.0, 0.0, 0.0, 0.0, 0.0],
    }
}

/// Compiles graph roots into tapes, reusing scratch space and sharing equal tapes.
pub(crate) struct Compiler<'g> {
    graph: &'g Graph,
    stamp: Vec<u32>,
    slot: Vec<u32>,
    generation: u32,
    shared: HashMap<Arc<Tape>, ()>,
    stack: Vec<u32>,
    reach: Vec<u32>,
}

/// A compiled instance: the program variables it reads (in slot order) and its block.
pub(crate) struct Compiled {
    pub(crate) vars: Vec<u32>,
    pub(crate) block: TapeBlock,
}

impl<'g> Compiler<'g> {
    pub(crate) fn new(graph: &'g Graph) -> Self {
        Self {
            graph,
            stamp: vec![0; graph.len()],
            slot: vec![0; graph.len()],
            generation: 0,
            shared: HashMap::new(),
            stack: Vec::new(),
            reach: Vec::new(),
        }
    }

    /// Number of distinct tapes produced so far.
    pub(crate) fn distinct_tapes(&self) -> usize {
        self.shared.len()
    }

    pub(crate) fn compile(&mut self, roots: &[u32]) -> Compiled {
        self.generation += 1;
        let generation = self.generation;
        self.reach.clear();
        self.stack.clear();
        for &r in roots {
            if self.stamp[r as usize] != generation {
                self.stamp[r as usize] = generation;
                self.stack.push(r);
            }
        }
        while let Some(n) = self.stack.pop() {
            self.reach.push(n);
            let node = self.graph.node(n);
            let visit = |m: u32, stack: &mut Vec<u32>, stamp: &mut Vec<u32>| {
                if stamp[m as usize] != generation {
                    stamp[m as usize] = generation;
                    stack.push(m);
                }
            };
            match node.op {
                Op::Const | Op::Var => {}
                op => {
                    visit(node.a, &mut self.stack, &mut self.stamp);
                    if is_binary(op) {
                        visit(node.b, &mut self.stack, &mut self.stamp);
                    }
                }
            }
        }
        // Node ids are topological.
        self.reach.sort_unstable();
        let mut vars = Vec::new();
        for &n in &self.reach {
            let node = self.graph.node(n);
            if node.op == Op::Var {
                self.slot[n as usize] = vars.len() as u32;
                vars.push(node.a);
            }
        }
        let inputs = vars.len();
        let mut code = Vec::with_capacity(self.reach.len() - inputs);
        for &n in &self.reach {
            let node = self.graph.node(n);
            match node.op {
                Op::Var => {}
                Op::Const => {
                    self.slot[n as usize] = (inputs + code.len()) as u32;
                    code.push(Ins {
                        op: Op::Const,
                        a: 0,
                        b: 0,
                        c: node.c.to_bits(),
                    });
                }
                op => {
                    let a = self.slot[node.a as usize];
                    let b = if is_binary(op) {
                        self.slot[node.b as usize]
                    } else {
                        0
                    };
                    self.slot[n as usize] = (inputs + code.len()) as u32;
                    code.push(Ins { op, a, b, c: 0 });
                }
            }
        }
        let outputs = roots.iter().map(|&r| self.slot[r as usize]).collect();
        let tape = Arc::new(Tape {
            inputs,
            code,
            outputs,
        });
        let tape = match self.shared.get_key_value(&tape) {
            Some((t, _)) => t.clone(),
            None => {
                self.shared.insert(tape.clone(), ());
                tape
            }
        };
        Compiled {
            vars,
            block: TapeBlock { tape },
        }
    }
}

impl TapeBlock {
    /// Number of instructions of its tape.
    pub fn instructions(&self) -> usize {
        self.tape.len()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use num_dual::{Dual64, DualSVec64, DualStruct, HyperDual64};

    /// A graph over 4 variables using every operation, with two outputs; it has more than
    /// 16 slots so the 32-slot path runs too.
    fn every_op(g: &mut Graph, x: [f64; 4]) -> Vec<u32> {
        let v: Vec<u32> = (0..4).map(|i| g.var(i as u32, x[i])).collect();
        let two = g.konst(2.0);
        let s = g.un(Op::Sin, v[0]);
        let c = g.un(Op::Cos, v[1]);
        let t = g.un(Op::Tan, v[2]);
        let m = g.bin(Op::Mul, s, v[3]);
        let d = g.bin(Op::Div, c, two);
        let e = g.bin(Op::Sub, d, t);
        let n = g.un(Op::Neg, e);
        let at = g.bin(Op::Atan2, v[0], v[1]);
        let h = g.bin(Op::Hypot, v[2], v[3]);
        let sq = g.un(Op::Sqrt, h);
        let d2 = g.bin(Op::Div, m, h);
        let w = g.un(Op::Wrap, at);
        let w2 = g.bin(Op::Add, w, two);
        let w3 = g.un(Op::Wrap, w2);
        let r0 = g.bin(Op::Add, n, sq);
        let r0 = g.bin(Op::Add, r0, w3);
        let r1 = g.bin(Op::Mul, d2, at);
        let r1 = g.bin(Op::Sub, r1, h);
        vec![r0, r1]
    }

    fn compiled(x: [f64; 4]) -> (Graph, Tape, Vec<u32>) {
        let mut g = Graph::default();
        let roots = every_op(&mut g, x);
        let c = Compiler::new(&g).compile(&roots);
        let tape = (*c.block.tape).clone();
        (g, tape, c.vars)
    }

    fn grad<const N: usize>(d: &DualSVec64<N>) -> [f64; N] {
        let mut g = [0.0; N];
        if let Some(v) = &d.eps.0 {
            for (j, gj) in g.iter_mut().enumerate() {
                *gj = v[j];
            }
        }
        g
    }

    fn f64_eval(tape: &Tape, x: &[f64]) -> Vec<f64> {
        let mut out = vec![0.0; tape.outputs.len()];
        tape.run(x, &mut out);
        out
    }

    #[test]
    fn first_order_path_matches_interpreted_duals_and_finite_differences() {
        // Includes a right angle for atan2 (x[1] = 0) and wraps away from the cut.
        for x in [
            [0.3, -1.2, 0.4, 2.0],
            [1.0, 0.0, -0.7, 0.5],
            [-0.8, -0.6, 1.1, -3.0],
            [0.0, 2.5, 0.2, 0.9],
        ] {
            let (_, tape, vars) = compiled(x);
            assert_eq!(vars, vec![0, 1, 2, 3]);
            assert!(tape.inputs + tape.len() > 16);
            let seeded: Vec<DualSVec64<4>> = (0..4)
                .map(|i| DualSVec64::<4>::from_re(x[i]).derivative(i))
                .collect();
            let zero = DualSVec64::<4>::from_re(0.0);
            let mut fast = [zero; 2];
            tape.run(&seeded, &mut fast);
            let mut slow = [zero; 2];
            let mut r = vec![zero; tape.inputs + tape.len()];
            tape.run_in(&seeded, &mut r, &mut slow);
            let fx = f64_eval(&tape, &x);
            let h = 1e-6;
            for o in 0..2 {
                assert_eq!(fast[o].re, fx[o], "value of output {o} at {x:?}");
                assert!((fast[o].re - slow[o].re).abs() < 1e-14);
                let gf = grad(&fast[o]);
                let gs = grad(&slow[o]);
                for j in 0..4 {
                    let mut xp = x;
                    let mut xm = x;
                    xp[j] += h;
                    xm[j] -= h;
                    let fd = (f64_eval(&tape, &xp)[o] - f64_eval(&tape, &xm)[o]) / (2.0 * h);
                    assert!(gf[j].is_finite(), "d{o}/dx{j} at {x:?}");
                    assert!(
                        (gf[j] - gs[j]).abs() < 1e-12 * (1.0 + gs[j].abs()),
                        "d{o}/dx{j} at {x:?}: {} vs {}",
                        gf[j],
                        gs[j]
                    );
                    assert!(
                        (gf[j] - fd).abs() < 1e-6 * (1.0 + fd.abs()),
                        "d{o}/dx{j} at {x:?}: {} vs fd {fd}",
                        gf[j]
                    );
                }
            }
        }
    }

    #[test]
    fn scalar_duals_and_hyper_duals_agree_with_the_fast_path() {
        let x = [1.0, 0.0, -0.7, 0.5];
        let (_, tape, _) = compiled(x);
        for j in 0..4 {
            let d: Vec<Dual64> = (0..4)
                .map(|i| {
                    let v = Dual64::from(x[i]);
                    if i == j { v.derivative() } else { v }
                })
                .collect();
            let mut out = [Dual64::from(0.0); 2];
            tape.run(&d, &mut out);
            // Hyper-dual first derivatives (generic interpreter) agree.
            let hd: Vec<HyperDual64> = (0..4)
                .map(|i| {
                    let v = HyperDual64::from(x[i]);
                    if i == j { v.derivative1() } else { v }
                })
                .collect();
            let mut hout = [HyperDual64::from(0.0); 2];
            tape.run(&hd, &mut hout);
            for o in 0..2 {
                assert!((out[o].re() - hout[o].re()).abs() < 1e-14 * (1.0 + out[o].re().abs()));
                assert!(out[o].eps.is_finite());
                assert!((out[o].eps - hout[o].eps1).abs() < 1e-12 * (1.0 + out[o].eps.abs()));
            }
        }
    }

    #[test]
    fn large_tapes_use_the_heap_path_and_agree() {
        // A chain of 100 operations over 3 variables (more than 64 slots).
        let x = [0.4, 1.3, -0.2];
        let mut g = Graph::default();
        let v: Vec<u32> = (0..3).map(|i| g.var(i as u32, x[i])).collect();
        let mut acc = v[0];
        for k in 0..100 {
            let s = g.un(Op::Sin, acc);
            acc = g.bin(Op::Add, s, v[1 + k % 2]);
        }
        let c = Compiler::new(&g).compile(&[acc]);
        let tape = (*c.block.tape).clone();
        assert!(tape.inputs + tape.len() > 64);
        let seeded: Vec<DualSVec64<3>> = (0..3)
            .map(|i| DualSVec64::<3>::from_re(x[i]).derivative(i))
            .collect();
        let zero = DualSVec64::<3>::from_re(0.0);
        let mut fast = [zero];
        tape.run(&seeded, &mut fast);
        let mut slow = [zero];
        let mut r = vec![zero; tape.inputs + tape.len()];
        tape.run_in(&seeded, &mut r, &mut slow);
        assert_eq!(fast[0].re, slow[0].re);
        let gf = grad(&fast[0]);
        let gs = grad(&slow[0]);
        for j in 0..3 {
            assert!((gf[j] - gs[j]).abs() < 1e-12 * (1.0 + gs[j].abs()), "{j}");
        }
    }

    fn hyper_seeded(x: &[f64], a: usize, b: usize) -> Vec<HyperDual64> {
        (0..x.len())
            .map(|j| {
                let mut d = HyperDual64::from(x[j]);
                if j == a {
                    d = d.derivative1();
                }
                if j == b {
                    d = d.derivative2();
                }
                d
            })
            .collect()
    }

    #[test]
    fn cached_second_order_path_matches_interpreted_hyper_duals() {
        let points = [
            [0.3, -1.2, 0.4, 2.0],
            [1.0, 0.0, -0.7, 0.5],
            [-0.8, -0.6, 1.1, -3.0],
        ];
        // A second, different tape over the same inputs, to alternate cache keys.
        let mut g2 = Graph::default();
        let v: Vec<u32> = (0..4).map(|i| g2.var(i as u32, 0.0)).collect();
        let m = g2.bin(Op::Mul, v[0], v[3]);
        let c = g2.un(Op::Cos, m);
        let r = g2.bin(Op::Div, c, v[2]);
        let other = Compiler::new(&g2).compile(&[r]).block;
        let zero = HyperDual64::from(0.0);
        // Twice over, so both cache misses and hits are exercised.
        for _ in 0..2 {
            for x in points {
                let mut g = Graph::default();
                let roots = every_op(&mut g, x);
                let blk = Compiler::new(&g).compile(&roots).block;
                for a in 0..4 {
                    for b in 0..4 {
                        let xs = hyper_seeded(&x, a, b);
                        let mut fast = [zero; 2];
                        blk.eval(&xs, &mut fast);
                        let mut slow = [zero; 2];
                        blk.tape.run(&xs, &mut slow);
                        for o in 0..2 {
                            let (f, s) = (fast[o], slow[o]);
                            let close = |p: f64, q: f64| (p - q).abs() <= 1e-12 * (1.0 + q.abs());
                            assert!(
                                close(f.re, s.re)
                                    && close(f.eps1, s.eps1)
                                    && close(f.eps2, s.eps2)
                                    && close(f.eps1eps2, s.eps1eps2),
                                "output {o}, pair ({a}, {b}) at {x:?}: {f:?} vs {s:?}"
                            );
                        }
                        // Interleave the other tape at a different point.
                        let mut o2 = [zero];
                        other.eval(&hyper_seeded(&[0.5, 0.1, 2.0, -1.0], a, b), &mut o2);
                        let mut s2 = [zero];
                        other
                            .tape
                            .run(&hyper_seeded(&[0.5, 0.1, 2.0, -1.0], a, b), &mut s2);
                        assert!((o2[0].eps1eps2 - s2[0].eps1eps2).abs() < 1e-12);
                    }
                }
            }
        }
    }
}
