//! The paper's user cost (eqs. 4–6), the kernel every window predictor spends its time in.
//!
//! A [`GoalModel`] precomputes what the cost needs of one goal's rollout; [`GoalSet`] holds the
//! models of one library version. The kernel computes the costs of a block of samples for every
//! goal, four samples side by side, in code compiled for AVX2 and FMA where the processor has
//! them; [`fast_acos`] is its arccos.

use std::sync::Arc;

use atmas_proto::msg::{GoalId, MotionLibrary};
use atmas_proto::vec3::{V3, norm, sub};

use super::Cosine;
use crate::Error;

/// `1/‖a‖`, 0 for the zero vector.
#[inline]
fn inv_norm(a: V3) -> f64 {
    let n = norm(a);
    if n > 0.0 { 1.0 / n } else { 0.0 }
}

/// `arccos` for `x ∈ [−1, 1]` to within 2·10⁻⁸ rad (Abramowitz & Stegun 4.4.46); outside it,
/// the value at the nearer end (0 or π), and 0 for NaN.
///
/// The cost takes one arccos per goal and sample; the library call is most of the predictor's
/// time, this polynomial a fraction of it, and its error is far below any difference between
/// two reaches.
#[inline]
pub fn fast_acos(x: f64) -> f64 {
    acos::<false>(x)
}

/// [`fast_acos`], its polynomial in fused multiply-adds when `FMA` (to be used only where the
/// processor has them: elsewhere `mul_add` is a library call).
#[inline(always)]
fn acos<const FMA: bool>(x: f64) -> f64 {
    let a = x.abs().min(1.0);
    // Estrin's scheme: evaluated in Horner's, the chain from the cost back to `a` is too deep
    // for the compiler to keep all of it in vector registers.
    let f = |x: f64, p: f64, c: f64| mul_add::<FMA>(x, p, c);
    let a2 = a * a;
    let a4 = a2 * a2;
    let poly = f(
        a4,
        f(
            a2,
            f(a, -0.001_262_491_1, 0.006_670_090_1),
            f(a, -0.017_088_125_6, 0.030_891_881_0),
        ),
        f(
            a2,
            f(a, -0.050_174_304_6, 0.088_978_987_4),
            f(a, -0.214_598_801_6, 1.570_796_305_0),
        ),
    );
    let r = (1.0 - a).sqrt() * poly;
    if x < 0.0 { std::f64::consts::PI - r } else { r }
}

/// `a·b + c`, rounded once when `FMA`.
#[inline(always)]
fn mul_add<const FMA: bool>(a: f64, b: f64, c: f64) -> f64 {
    if FMA { a.mul_add(b, c) } else { a * b + c }
}

/// One goal's offline motion `y_dmp(g)`, with what the cost needs precomputed.
#[derive(Debug, Clone)]
pub struct GoalModel {
    /// The goal.
    pub id: GoalId,
    /// `y_dmp(g)`: the DMP rollout, N samples.
    pub rollout: Vec<V3>,
    y0: V3,
    yg: V3,
    inv_extent: f64,
    /// N, the number of rollout samples.
    len: f64,
    /// The reference sample for each `uptoIndex` in `0..=N` (Algorithm 2): the last sample of
    /// `y_dmp[0:uptoIndex]`, or the first when `uptoIndex` is 0; indexed by `uptoIndex`, it
    /// needs no further arithmetic on the index. As the absolute cosine reads it: `r`.
    absolute: Vec<Reference>,
    /// The same samples as the displacement cosine reads them: `r − y0`.
    displaced: Vec<Reference>,
}

/// One rollout sample as one form of the cosine reads it (`q = r` or `q = r − y0`), in 32
/// aligned bytes: the cost reads a single sample per goal and position, at an index that
/// depends on both; a table per form keeps the half that form never reads out of the cache.
#[derive(Debug, Clone, Copy)]
#[repr(C, align(32))]
struct Reference {
    q: V3,
    /// `1/‖q‖` (0 for a zero vector).
    inv_q: f64,
}

impl Reference {
    fn new(q: V3) -> Self {
        Self {
            q,
            inv_q: inv_norm(q),
        }
    }
}

impl GoalModel {
    /// A model from a rollout of at least two samples whose end differs from its start.
    pub fn new(id: GoalId, rollout: Vec<V3>) -> Result<Self, Error> {
        let bad = |reason: &str| Error::Library(format!("goal {id}: {reason}"));
        if rollout.len() < 2 {
            return Err(bad("rollout has fewer than 2 samples"));
        }
        if rollout.iter().flatten().any(|v| !v.is_finite()) {
            return Err(bad("rollout is not finite"));
        }
        let (y0, yg) = (rollout[0], rollout[rollout.len() - 1]);
        let extent = norm(sub(yg, y0));
        if extent < 1e-9 {
            return Err(bad("rollout ends where it starts"));
        }
        let references = || std::iter::once(&y0).chain(&rollout);
        let absolute = references().map(|&r| Reference::new(r)).collect();
        let displaced = references().map(|&r| Reference::new(sub(r, y0))).collect();
        Ok(Self {
            id,
            len: rollout.len() as f64,
            rollout,
            y0,
            yg,
            inv_extent: 1.0 / extent,
            absolute,
            displaced,
        })
    }

    /// Start of the offline motion, `y0`.
    pub fn start(&self) -> V3 {
        self.y0
    }

    /// End of the offline motion, `yg`: the goal's position.
    pub fn end(&self) -> V3 {
        self.yg
    }

    /// Algorithm 2: the index of the reference sample for position `y`, through the
    /// trajectory ratio `t_r = ‖y − y0‖ / ‖yg − y0‖` (eq. 4).
    #[inline]
    pub fn reference_index(&self, y: V3) -> usize {
        self.upto_index(norm(sub(y, self.y0))).saturating_sub(1)
    }

    /// `uptoIndex = ⌊t_r·N⌋` (N when `t_r ≥ 1`) from `‖y − y0‖`.
    #[inline(always)]
    fn upto_index(&self, distance_from_start: f64) -> usize {
        let ratio = distance_from_start * self.inv_extent;
        // A select rather than an early return keeps this branch-free. Through i64 because x86
        // converts to signed integers in one instruction (exact below 2^63; NaN gives 0).
        let upto = if ratio >= 1.0 {
            self.len
        } else {
            ratio * self.len
        } as i64 as usize;
        // ⌊t_r·N⌋ ≤ N already; the bound only spares the indexing its check.
        upto.min(self.absolute.len() - 1)
    }

    /// One sample's term of the user cost (eq. 6): angle between `y` and its reference plus
    /// their distance. `cosine` picks absolute positions (the paper) or displacements from `y0`.
    pub fn cost(&self, y: V3, cosine: Cosine) -> f64 {
        let chunk = y.map(|c| [c; LANES]);
        let mut sum = [0.0];
        let mut scratch = Scratch::new(1, 1);
        block_costs(
            std::slice::from_ref(self),
            cosine,
            &[chunk],
            &mut scratch,
            &mut sum,
        );
        sum[0]
    }
}

/// Samples whose costs are computed side by side: one AVX2 vector of `f64`, or two SSE2
/// vectors on processors without it.
pub(super) const LANES: usize = 4;

/// Values for `LANES` samples.
type Lanes = [f64; LANES];

/// `LANES` samples, one array per coordinate.
pub(super) type Chunk = [Lanes; 3];

#[inline(always)]
fn lanes(f: impl FnMut(usize) -> f64) -> Lanes {
    std::array::from_fn(f)
}

/// What the first pass of [`block_costs`] leaves for the second, for one goal and chunk.
#[derive(Debug, Clone, Copy, Default)]
struct Terms {
    /// `‖y − y0‖`.
    dy_norm: Lanes,
    /// `uptoIndex` (Algorithm 2).
    upto: [usize; LANES],
}

/// Room for the terms of [`block_costs`], for blocks of a fixed number of samples.
#[derive(Debug, Clone)]
pub(super) struct Scratch {
    /// Goal by goal, chunk by chunk.
    terms: Vec<Terms>,
    /// `1/‖y‖` (0 for the zero vector) per chunk, for the absolute cosine.
    inv_y: Vec<Lanes>,
    /// Per chunk, all ones in the lanes that hold one of the block's samples, zero past the
    /// last: the last chunk's other lanes hold stale samples.
    keep: Vec<[u64; LANES]>,
}

impl Scratch {
    /// Room for `goals` goals and blocks of `samples` samples.
    pub(super) fn new(goals: usize, samples: usize) -> Self {
        let chunks = samples.div_ceil(LANES);
        Self {
            terms: vec![Terms::default(); goals * chunks],
            inv_y: vec![[0.0; LANES]; chunks],
            keep: (0..chunks)
                .map(|c| std::array::from_fn(|l| if c * LANES + l < samples { !0 } else { 0 }))
                .collect(),
        }
    }
}

/// Sets `sums[g]` to the sum of the costs of the block's samples in `chunks` (as many as
/// `scratch` was made for) for goal `goals[g]`.
///
/// One cost is a long chain of dependent steps (two square roots, the table look-up, a
/// division, the arccos polynomial), too long for the processor to overlap enough of them
/// when each is computed whole. Two passes over every goal and chunk cut it in halves short
/// enough: ‖y − y0‖ and the reference's index, then the rest. Within a chunk every step is a
/// select rather than a branch, so it compiles to one vector operation for the chunk's samples.
pub(super) fn block_costs(
    goals: &[GoalModel],
    cosine: Cosine,
    chunks: &[Chunk],
    scratch: &mut Scratch,
    sums: &mut [f64],
) {
    match cosine {
        Cosine::Absolute => dispatch::<false>(goals, chunks, scratch, sums),
        Cosine::Displacement => dispatch::<true>(goals, chunks, scratch, sums),
    }
}

/// [`passes`] compiled for AVX2 and FMA where the processor has them, for plain x86-64
/// (SSE2) elsewhere.
///
/// The costs are bound by the number of instructions: a vector of four samples does in one
/// instruction what takes two in SSE2, and a fused multiply-add is one where SSE2 needs two.
/// The default target cannot assume either, hence the check at run time. The only unsafe code
/// of the workspace: calling a function compiled for features the processor may lack.
#[allow(unsafe_code)]
#[inline]
fn dispatch<const DISPLACED: bool>(
    goals: &[GoalModel],
    chunks: &[Chunk],
    scratch: &mut Scratch,
    sums: &mut [f64],
) {
    #[cfg(target_arch = "x86_64")]
    {
        #[target_feature(enable = "avx2,fma")]
        unsafe fn wide<const DISPLACED: bool>(
            goals: &[GoalModel],
            chunks: &[Chunk],
            scratch: &mut Scratch,
            sums: &mut [f64],
        ) {
            passes::<DISPLACED, true>(goals, chunks, scratch, sums);
        }
        // The result is cached after the first call: a load and a test.
        if std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma")
        {
            // SAFETY: `wide` needs nothing but AVX2 and FMA, and the processor has both: that
            // is the condition just checked.
            unsafe { wide::<DISPLACED>(goals, chunks, scratch, sums) };
            return;
        }
    }
    passes::<DISPLACED, false>(goals, chunks, scratch, sums);
}

/// [`block_costs`] with the cosine and the use of fused multiply-adds as constants.
#[inline(always)]
fn passes<const DISPLACED: bool, const FMA: bool>(
    goals: &[GoalModel],
    chunks: &[Chunk],
    scratch: &mut Scratch,
    sums: &mut [f64],
) {
    // 2^52: adding it to a non-negative x < 2^51 leaves round(x) in the low mantissa bits,
    // which floors in vector registers where neither SSE2 nor AVX2 has a vector
    // float-to-integer conversion of 64-bit lanes.
    const MAGIC: f64 = 4_503_599_627_370_496.0;
    let per_goal = chunks.len().max(1);
    let dot = |a: &Chunk, b: &Chunk, l: usize| {
        mul_add::<FMA>(
            a[2][l],
            b[2][l],
            mul_add::<FMA>(a[1][l], b[1][l], a[0][l] * b[0][l]),
        )
    };
    if !DISPLACED {
        for (y, inv_y) in chunks.iter().zip(scratch.inv_y.iter_mut()) {
            *inv_y = lanes(|l| {
                let y2 = dot(y, y, l);
                if y2 > 0.0 { 1.0 / y2.sqrt() } else { 0.0 }
            });
        }
    }
    for (m, terms) in goals.iter().zip(scratch.terms.chunks_mut(per_goal)) {
        for (y, t) in chunks.iter().zip(terms.iter_mut()) {
            let dy: Chunk = std::array::from_fn(|a| lanes(|l| y[a][l] - m.y0[a]));
            t.dy_norm = lanes(|l| dot(&dy, &dy, l).sqrt());
            // uptoIndex = ⌊t_r·N⌋ as upto_index computes it, NaN included (it gives N here).
            let upto = lanes(|l| {
                let ratio = t.dy_norm[l] * m.inv_extent;
                if ratio < 1.0 { ratio * m.len } else { m.len }
            });
            t.upto = std::array::from_fn(|l| {
                let shifted = upto[l] + MAGIC;
                let rounded_up = (shifted - MAGIC > upto[l]) as u64;
                (shifted.to_bits() - MAGIC.to_bits() - rounded_up) as usize
            });
        }
    }
    let goal_terms = scratch.terms.chunks(per_goal);
    for ((m, terms), sum) in goals.iter().zip(goal_terms).zip(sums.iter_mut()) {
        let table = if DISPLACED { &m.displaced } else { &m.absolute };
        let mut acc = [0.0; LANES];
        let samples = chunks
            .iter()
            .zip(terms)
            .zip(&scratch.inv_y)
            .zip(&scratch.keep);
        for (((y, t), inv_y), keep) in samples {
            // ⌊t_r·N⌋ ≤ N, within the table: the check never fails, and is cheaper than a
            // clamp the compiler could see through.
            let s: [&Reference; LANES] = std::array::from_fn(|l| &table[t.upto[l]]);
            let q: Chunk = std::array::from_fn(|a| lanes(|l| s[l].q[a]));
            let inv_q = lanes(|l| s[l].inv_q);
            let cos;
            let e: Chunk;
            if DISPLACED {
                let dy: Chunk = std::array::from_fn(|a| lanes(|l| y[a][l] - m.y0[a]));
                cos = lanes(|l| {
                    // A zero vector has no direction: count it as aligned rather than NaN. The
                    // quotient is computed before the test so that the test is a select.
                    let c = dot(&dy, &q, l) * (inv_q[l] / t.dy_norm[l]);
                    if t.dy_norm[l] * inv_q[l] > 0.0 {
                        c
                    } else {
                        1.0
                    }
                });
                // y − r = (y − y0) − (r − y0): the displacements already loaded.
                e = std::array::from_fn(|a| lanes(|l| dy[a][l] - q[a][l]));
            } else {
                cos = lanes(|l| {
                    let scale = inv_y[l] * inv_q[l];
                    if scale > 0.0 {
                        dot(y, &q, l) * scale
                    } else {
                        1.0
                    }
                });
                e = std::array::from_fn(|a| lanes(|l| y[a][l] - q[a][l]));
            }
            // acos saturates outside [−1, 1], as a clamp would.
            let cost = lanes(|l| acos::<FMA>(cos[l]) + dot(&e, &e, l).sqrt());
            // Masked rather than skipped, so that the sum stays one vector addition.
            acc = lanes(|l| acc[l] + f64::from_bits(cost[l].to_bits() & keep[l]));
        }
        *sum = acc.iter().sum();
    }
}

/// The goals of one motion-library version, shared by every robot's predictor.
#[derive(Debug, Clone)]
pub struct GoalSet {
    /// Library version the models come from.
    pub version: u64,
    /// One model per goal.
    pub goals: Vec<GoalModel>,
}

impl GoalSet {
    /// The goal models of `library`.
    pub fn from_library(library: &MotionLibrary) -> Result<Arc<Self>, Error> {
        let goals = library
            .primitives
            .iter()
            .map(|p| GoalModel::new(p.goal, p.rollout.clone()))
            .collect::<Result<Vec<_>, _>>()?;
        if goals.is_empty() {
            return Err(Error::Library(format!(
                "library version {} has no goals",
                library.version
            )));
        }
        Ok(Arc::new(Self {
            version: library.version,
            goals,
        }))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::intent::paper::{paper_cost, random_goals, random_path};
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    #[test]
    fn fast_acos_is_within_its_bound() {
        let worst = (0..=200_000)
            .map(|i| -1.0 + i as f64 / 100_000.0)
            .map(|x: f64| (fast_acos(x) - x.acos()).abs())
            .fold(0.0, f64::max);
        assert!(worst < 3e-8, "worst error {worst}");
    }

    #[test]
    fn fast_acos_saturates_outside_its_domain() {
        for (x, end) in [
            (1.5, 1.0),
            (f64::INFINITY, 1.0),
            (-1.5, -1.0),
            (-1e300, -1.0),
        ] {
            assert_eq!(fast_acos(x), fast_acos(end));
        }
        assert_eq!(fast_acos(f64::NAN), 0.0);
    }

    /// [`GoalModel::cost`] through the code for processors without AVX2 and FMA, whichever
    /// this one has.
    fn portable_cost(g: &GoalModel, y: V3, cosine: Cosine) -> f64 {
        let mut sum = [0.0];
        let mut scratch = Scratch::new(1, 1);
        let (goals, chunks) = (std::slice::from_ref(g), [y.map(|c| [c; LANES])]);
        match cosine {
            Cosine::Absolute => passes::<false, false>(goals, &chunks, &mut scratch, &mut sum),
            Cosine::Displacement => passes::<true, false>(goals, &chunks, &mut scratch, &mut sum),
        }
        sum[0]
    }

    #[test]
    fn the_vectorised_cost_is_the_papers() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let goals = random_goals(&mut rng);
        let odd: Vec<V3> = goals
            .goals
            .iter()
            .flat_map(|g| [g.start(), g.end()])
            .collect();
        for (y, tolerance) in random_path(&mut rng, 2000)
            .into_iter()
            .map(|y| (y, 1e-9))
            // On a reference sample the cosine is 1 up to rounding, where arccos turns one ulp
            // into √(2·2⁻⁵²) ≈ 1.5·10⁻⁸.
            .chain(odd.into_iter().chain([[0.0; 3]]).map(|y| (y, 1e-7)))
        {
            for g in &goals.goals {
                for cosine in [Cosine::Absolute, Cosine::Displacement] {
                    let paper = paper_cost(&g.rollout, y, cosine);
                    for ours in [g.cost(y, cosine), portable_cost(g, y, cosine)] {
                        assert!(
                            (ours - paper).abs() < tolerance,
                            "{y:?} {cosine:?}: {ours} vs {paper}"
                        );
                    }
                }
            }
        }
    }
}
