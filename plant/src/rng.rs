//! The plant's seeded random streams: ChaCha8 generators, so a seed reproduces a run.
//!
//! Each effect draws from its own stream of the seed ([`Stream`]): the load cell draws its
//! noise at every conversion, so on a shared stream switching the noise on (or, when it drew
//! every step, the step size) changed every later arrival and every feed's flow variation.

use rand::{Rng as _, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Exp, StandardNormal};

#[derive(Debug, Clone)]
pub(crate) struct Rng(ChaCha8Rng);

/// The plant's independent random streams of one seed.
#[derive(Debug, Clone, Copy)]
pub(crate) enum Stream {
    /// When the animals arrive and which one comes.
    Animals = 0,
    /// Each feed's flow variation.
    Flow = 1,
    /// The load cell's noise: one draw per conversion (`load_cell_rate_hz`), so the same
    /// seed gives the same noise at any plant step.
    LoadCell = 2,
}

impl Rng {
    pub(crate) fn new(seed: u64, stream: Stream) -> Self {
        let mut r = ChaCha8Rng::seed_from_u64(seed);
        r.set_stream(stream as u64);
        Rng(r)
    }
    /// Exponential with the given mean (0 or less gives 0).
    pub(crate) fn exp(&mut self, mean: f64) -> f64 {
        match Exp::new(1.0 / mean) {
            Ok(d) if mean > 0.0 => d.sample(&mut self.0),
            _ => 0.0,
        }
    }
    /// Standard normal.
    pub(crate) fn normal(&mut self) -> f64 {
        StandardNormal.sample(&mut self.0)
    }
    /// Uniform integer in 0..n (n > 0).
    pub(crate) fn below(&mut self, n: usize) -> usize {
        self.0.random_range(0..n)
    }
}
