//! The only place that uses rayon. Every parallel loop of the engine goes through [`Exec`],
//! whose work split depends only on the data size (fixed chunk lengths), never on the number
//! of threads, and whose results are gathered in index order: a run gives bit-identical
//! results with any thread count. Which thread runs a job (a fixed owner per sphere range,
//! so that a thread's spheres stay in its cache from one loop to the next) changes no result.

use std::ops::Range;
use std::sync::Arc;

/// How the pipeline's loops run.
#[derive(Debug, Clone)]
pub enum Exec {
    Serial,
    Parallel(Arc<rayon::ThreadPool>),
}

impl Exec {
    /// `threads <= 1` gives the serial executor.
    pub fn with_threads(threads: usize) -> Result<Exec, crate::DemError> {
        if threads <= 1 {
            return Ok(Exec::Serial);
        }
        rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .map(|p| Exec::Parallel(Arc::new(p)))
            .map_err(|e| crate::DemError::Config(format!("thread pool of {threads}: {e}")))
    }

    pub fn threads(&self) -> usize {
        match self {
            Exec::Serial => 1,
            Exec::Parallel(p) => p.current_num_threads(),
        }
    }

    /// Runs `f` on one of the pool's threads (directly when serial), so that the parallel
    /// loops inside it start from a worker: the calling thread does not wait on a latch for
    /// each loop and the pool's threads are not woken from outside at every loop.
    pub fn install<R, F>(&self, f: F) -> R
    where
        R: Send,
        F: FnOnce() -> R + Send,
    {
        match self {
            Exec::Serial => f(),
            Exec::Parallel(p) => p.install(f),
        }
    }

    /// `out = [f(0), f(1), ..., f(n-1)]`, reusing `out`'s allocation.
    pub fn map_into<T, F>(&self, n: usize, out: &mut Vec<T>, f: F)
    where
        T: Send,
        F: Fn(usize) -> T + Sync + Send,
    {
        match self {
            Exec::Serial => {
                out.clear();
                out.extend((0..n).map(f));
            }
            Exec::Parallel(p) => {
                use rayon::prelude::*;
                p.install(|| {
                    (0..n)
                        .into_par_iter()
                        .with_min_len(256)
                        .map(f)
                        .collect_into_vec(out)
                });
            }
        }
    }

    /// Concatenation of `f(chunk)` over fixed chunks `[0, chunk), [chunk, 2 chunk), ...` of
    /// `0..n`, in order.
    pub fn flat_map_chunks<T, F>(&self, n: usize, chunk: usize, f: F) -> Vec<T>
    where
        T: Send,
        F: Fn(Range<usize>) -> Vec<T> + Sync + Send,
    {
        let chunk = chunk.max(1);
        let nc = n.div_ceil(chunk);
        let range = |c: usize| c * chunk..((c + 1) * chunk).min(n);
        let parts: Vec<Vec<T>> = match self {
            Exec::Serial => (0..nc).map(|c| f(range(c))).collect(),
            Exec::Parallel(p) => {
                use rayon::prelude::*;
                p.install(|| (0..nc).into_par_iter().map(|c| f(range(c))).collect())
            }
        };
        let total = parts.iter().map(Vec::len).sum();
        let mut out = Vec::with_capacity(total);
        for p in parts {
            out.extend(p);
        }
        out
    }

    /// `[f(chunk 0), f(chunk 1), ...]` over fixed chunks of `0..n`, in order (not flattened).
    pub fn map_chunks<R, F>(&self, n: usize, chunk: usize, f: F) -> Vec<R>
    where
        R: Send,
        F: Fn(Range<usize>) -> R + Sync + Send,
    {
        let chunk = chunk.max(1);
        let nc = n.div_ceil(chunk);
        let range = |c: usize| c * chunk..((c + 1) * chunk).min(n);
        match self {
            Exec::Serial => (0..nc).map(|c| f(range(c))).collect(),
            Exec::Parallel(p) => {
                use rayon::prelude::*;
                p.install(|| (0..nc).into_par_iter().map(|c| f(range(c))).collect())
            }
        }
    }

    /// Items that own contiguous runs of a second array (bodies and their spheres):
    /// `f(items[a..b], starts[a], runs[starts[a]..starts[b]])` over fixed chunks `a..b` of
    /// `chunk` items; `starts` has one entry per item plus the end. Results in chunk order.
    pub fn for_runs<A, B, R, F>(
        &self,
        chunk: usize,
        items: &mut [A],
        starts: &[u32],
        runs: &mut [B],
        f: F,
    ) -> Vec<R>
    where
        A: Send,
        B: Send,
        R: Send,
        F: Fn(&mut [A], usize, &mut [B]) -> R + Sync + Send,
    {
        let chunk = chunk.max(1);
        let n = items.len();
        assert_eq!(starts.len(), n + 1, "one run start per item plus the end");
        let mut jobs = Vec::with_capacity(n.div_ceil(chunk));
        let (mut it, mut rs) = (items, runs);
        let mut a = 0;
        while a < n {
            let b = (a + chunk).min(n);
            let (x, rest) = std::mem::take(&mut it).split_at_mut(b - a);
            it = rest;
            let (y, rest) = std::mem::take(&mut rs).split_at_mut((starts[b] - starts[a]) as usize);
            rs = rest;
            jobs.push((x, starts[a] as usize, y));
            a = b;
        }
        match self {
            Exec::Serial => jobs.into_iter().map(|(x, s, y)| f(x, s, y)).collect(),
            Exec::Parallel(p) => {
                let total = starts[n] as usize;
                let jobs = jobs.into_iter().map(|j| (j.1, j)).collect();
                by_owner(p, total, jobs, |(x, s, y)| f(x, s, y))
            }
        }
    }

    /// The phased block loop of the force sums. `blocks` = `[0, s1, ..., n]` partitions the
    /// spheres; block b gets `acc[blocks[b]..blocks[b + phases]]` (its own and the next
    /// `phases − 1` blocks' spheres) and its own slots `p[pstart[blocks[b]]..pstart[blocks[b +
    /// 1]]]`, `w[wstart[..]..]`. The blocks b ≡ 0 (mod `phases`) run first (in parallel:
    /// their `acc` ranges are disjoint), then b ≡ 1, and so on. `f(b, s0, s1, acc, p, w)` is
    /// called with the block's sphere range `s0..s1`; the sum of its results is returned.
    /// The order in which any element of `acc` is written does not depend on the thread
    /// count. `times` keeps each block's measured time of the last call; on a pool, the
    /// blocks of a phase go to the threads in contiguous runs of equal measured time (which
    /// thread runs a block changes no result).
    #[allow(clippy::too_many_arguments)]
    pub fn phased_blocks<A, P, W, F>(
        &self,
        phases: usize,
        blocks: &[u32],
        acc: &mut [A],
        pstart: &[u32],
        p: &mut [P],
        wstart: &[u32],
        w: &mut [W],
        times: &mut Vec<f64>,
        f: F,
    ) -> u64
    where
        A: Send,
        P: Send,
        W: Send,
        F: Fn(usize, usize, usize, &mut [A], &mut [P], &mut [W]) -> u64 + Sync + Send,
    {
        let m = blocks.len().saturating_sub(1);
        let bnd = |b: usize| blocks[b.min(m)] as usize;
        let mut total = 0;
        let phases = phases.max(1);
        for phase in 0..phases {
            let ids: Vec<usize> = (phase..m).step_by(phases).collect();
            let accs = split_disjoint(&mut *acc, ids.iter().map(|&b| bnd(b)..bnd(b + phases)));
            let ps = split_disjoint(
                &mut *p,
                ids.iter()
                    .map(|&b| pstart[bnd(b)] as usize..pstart[bnd(b + 1)] as usize),
            );
            let ws = split_disjoint(
                &mut *w,
                ids.iter()
                    .map(|&b| wstart[bnd(b)] as usize..wstart[bnd(b + 1)] as usize),
            );
            let jobs: Vec<_> = ids
                .iter()
                .copied()
                .zip(accs)
                .zip(ps)
                .zip(ws)
                .map(|(((b, a), p), w)| (b, a, p, w))
                .collect();
            let run = |(b, a, p, w): (usize, &mut [A], &mut [P], &mut [W])| {
                f(b, bnd(b), bnd(b + 1), a, p, w)
            };
            total += match self {
                Exec::Serial => jobs.into_iter().map(run).sum::<u64>(),
                Exec::Parallel(pool) => {
                    // Owners by the blocks' measured times of the last call (equal shares of
                    // this phase's time), by sphere range until every block has one.
                    if times.len() != m {
                        times.clear();
                        times.resize(m, 0.0);
                    }
                    let tot: f64 = ids.iter().map(|&b| times[b]).sum();
                    let timed = ids.iter().all(|&b| times[b] > 0.0);
                    const SHARES: usize = 1 << 20;
                    let mut cum = 0.0;
                    let jobs = jobs
                        .into_iter()
                        .map(|j| {
                            let key = if timed {
                                // A block goes to the thread that holds its midpoint: the
                                // split is then off by at most half a block (by its start,
                                // the first thread took every straddling block whole; on
                                // the wedge its share ran 30 % above the other's).
                                let k = ((cum + 0.5 * times[j.0]) / tot * SHARES as f64) as usize;
                                cum += times[j.0];
                                k
                            } else {
                                bnd(j.0)
                            };
                            (key, j)
                        })
                        .collect();
                    let n = if timed { SHARES } else { bnd(m) };
                    let out = by_owner(pool, n, jobs, |j| {
                        let t0 = std::time::Instant::now();
                        let c = run(j);
                        (c, t0.elapsed().as_secs_f64())
                    });
                    let mut sum = 0;
                    for (&b, (c, dt)) in ids.iter().zip(out) {
                        times[b] = dt.max(1e-9);
                        sum += c;
                    }
                    sum
                }
            };
        }
        total
    }

    /// `f(i, &mut data[i])` for every element.
    pub fn for_each_mut<T, F>(&self, data: &mut [T], f: F)
    where
        T: Send,
        F: Fn(usize, &mut T) + Sync + Send,
    {
        match self {
            Exec::Serial => data.iter_mut().enumerate().for_each(|(i, x)| f(i, x)),
            Exec::Parallel(p) => {
                use rayon::prelude::*;
                p.install(|| {
                    data.par_iter_mut()
                        .with_min_len(256)
                        .enumerate()
                        .for_each(|(i, x)| f(i, x))
                });
            }
        }
    }

    /// Runs independent jobs (e.g. rate-table cases) on this executor's threads; results in
    /// input order.
    pub fn run_jobs<T, R, F>(&self, jobs: Vec<T>, f: F) -> Vec<R>
    where
        T: Send,
        R: Send,
        F: Fn(T) -> R + Sync + Send,
    {
        match self {
            Exec::Serial => jobs.into_iter().map(f).collect(),
            Exec::Parallel(p) => {
                use rayon::prelude::*;
                p.install(|| jobs.into_par_iter().with_max_len(1).map(f).collect())
            }
        }
    }
}

/// Runs `jobs` (in increasing `key` order, keys in `0..n`) on the pool's threads with a
/// fixed owner per job: thread k takes the jobs whose key lies in its k-th of `0..n`, so the
/// same thread touches the same spheres in every loop of a step and the data stay in its
/// cache. Results in job order.
fn by_owner<J, R, F>(pool: &rayon::ThreadPool, n: usize, jobs: Vec<(usize, J)>, f: F) -> Vec<R>
where
    J: Send,
    R: Send,
    F: Fn(J) -> R + Sync + Send,
{
    let t = pool.current_num_threads().max(1);
    let mut groups: Vec<Vec<J>> = (0..t).map(|_| Vec::new()).collect();
    for (key, j) in jobs {
        let k = (key * t).checked_div(n).unwrap_or(0).min(t - 1);
        groups[k].push(j);
    }
    let groups: Vec<std::sync::Mutex<Vec<J>>> =
        groups.into_iter().map(std::sync::Mutex::new).collect();
    let parts = pool.broadcast(|ctx| {
        let mine = match groups[ctx.index()].lock() {
            Ok(mut g) => std::mem::take(&mut *g),
            Err(_) => Vec::new(),
        };
        mine.into_iter().map(&f).collect::<Vec<R>>()
    });
    parts.into_iter().flatten().collect()
}

/// Disjoint sub-slices at increasing, non-overlapping `ranges` of `s`.
fn split_disjoint<T>(mut s: &mut [T], ranges: impl Iterator<Item = Range<usize>>) -> Vec<&mut [T]> {
    let mut out = Vec::new();
    let mut base = 0;
    for r in ranges {
        let (_, rest) = std::mem::take(&mut s).split_at_mut(r.start - base);
        let (mid, rest) = rest.split_at_mut(r.end - r.start);
        out.push(mid);
        s = rest;
        base = r.end;
    }
    out
}
