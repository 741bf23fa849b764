//! Compiled constraint instances: a flat, slot-indexed instruction tape per instance,
//! evaluated generically over the engine's scalar (f64 or dual numbers). Instances with the
//! same structure (e.g. every `basic[n]` of the lifted formulation) share one tape.

use std::collections::HashMap;
use std::sync::Arc;

use num_dual::DualNum;

use crate::engine::Block;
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

    /// Evaluate with any scalar type. Small tapes use a stack buffer (no allocation).
    #[inline]
    pub(crate) fn run<D: DualNum<Primitive = f64> + Copy>(&self, x: &[D], out: &mut [D]) {
        let slots = self.inputs + self.code.len();
        if slots <= 16 {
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
                Op::Atan2 => a.atan2(r[ins.b as usize]),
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
        self.tape.run(x, out);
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
