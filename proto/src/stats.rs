//! Percentiles of measured samples, one definition for every figure ATMAS reports (health,
//! the console's glass-to-glass line, the benchmarks).

/// The `q`-quantile (`0 ≤ q ≤ 1`) of `sorted` (ascending): the sample nearest rank
/// `q·(n − 1)`, so every reported figure is a value that was measured. `None` when empty.
pub fn percentile<T: Copy>(sorted: &[T], q: f64) -> Option<T> {
    let last = sorted.len().checked_sub(1)?;
    let rank = (last as f64 * q.clamp(0.0, 1.0)).round() as usize;
    sorted.get(rank.min(last)).copied()
}

/// Sorts `samples` (NaN last) and takes each of `qs` from them; `None` when empty.
pub fn percentiles<const N: usize>(samples: &mut [f64], qs: [f64; N]) -> Option<[f64; N]> {
    samples.sort_by(f64::total_cmp);
    let mut out = [0.0; N];
    for (o, q) in out.iter_mut().zip(qs) {
        *o = percentile(samples, q)?;
    }
    Some(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_percentile_is_the_nearest_ranked_sample() {
        let v: Vec<u64> = (1..=101).collect();
        assert_eq!(percentile(&v, 0.0), Some(1));
        assert_eq!(percentile(&v, 0.5), Some(51));
        assert_eq!(percentile(&v, 0.99), Some(100));
        assert_eq!(percentile(&v, 1.0), Some(101));
        assert_eq!(percentile(&v, 7.0), Some(101), "q is clamped");
        assert_eq!(percentile::<u64>(&[], 0.5), None);
        assert_eq!(percentile(&[4.0], 0.99), Some(4.0));
    }

    #[test]
    fn percentiles_sort_first() {
        let mut v = [3.0, 1.0, 2.0, 5.0, 4.0];
        assert_eq!(percentiles(&mut v, [0.5, 1.0]), Some([3.0, 5.0]));
        assert_eq!(percentiles(&mut [], [0.5]), None);
    }
}
