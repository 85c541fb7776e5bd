//! The statistics checked against worked examples whose answers come from implementations not
//! written here: statsmodels 0.15.0 (`AnovaRM`) and scipy 1.17.1 (`tukey_hsd`,
//! `friedmanchisquare`), as printed by `tests/reference.py` next to this file.

use atmas_analysis::{Error, friedman, rm_anova, tukey_hsd};

/// 7 participants × 3 methods × 2 trials (participant, method, time s), from
/// `reference.py`'s seeded draw.
const TRIALS: [(usize, usize, f64); 42] = [
    (0, 0, 40.6),
    (0, 0, 39.46),
    (0, 1, 39.42),
    (0, 1, 40.29),
    (0, 2, 43.02),
    (0, 2, 45.12),
    (1, 0, 43.04),
    (1, 0, 42.78),
    (1, 1, 46.2),
    (1, 1, 45.93),
    (1, 2, 49.23),
    (1, 2, 47.16),
    (2, 0, 41.3),
    (2, 0, 37.22),
    (2, 1, 40.2),
    (2, 1, 37.31),
    (2, 2, 42.33),
    (2, 2, 41.23),
    (3, 0, 36.76),
    (3, 0, 39.84),
    (3, 1, 40.81),
    (3, 1, 40.12),
    (3, 2, 39.26),
    (3, 2, 43.22),
    (4, 0, 40.08),
    (4, 0, 36.79),
    (4, 1, 40.1),
    (4, 1, 39.1),
    (4, 2, 43.24),
    (4, 2, 46.98),
    (5, 0, 37.51),
    (5, 0, 39.35),
    (5, 1, 37.61),
    (5, 1, 38.55),
    (5, 2, 42.8),
    (5, 2, 42.7),
    (6, 0, 36.48),
    (6, 0, 39.04),
    (6, 1, 34.43),
    (6, 1, 39.24),
    (6, 2, 41.56),
    (6, 2, 40.04),
];

/// Each participant's mean per method, as `AnovaRM(aggregate_func='mean')` aggregates.
fn cell_means() -> Vec<Vec<f64>> {
    let mut sums = vec![vec![(0.0, 0u32); 3]; 7];
    for (p, m, t) in TRIALS {
        sums[p][m].0 += t;
        sums[p][m].1 += 1;
    }
    sums.iter()
        .map(|row| row.iter().map(|(s, n)| s / f64::from(*n)).collect())
        .collect()
}

fn close(what: &str, got: f64, expected: f64, tolerance: f64) {
    assert!(
        (got - expected).abs() <= tolerance * expected.abs().max(1e-300),
        "{what}: {got} vs {expected}"
    );
}

#[test]
fn the_repeated_measures_anova_matches_statsmodels() {
    let anova = rm_anova(&cell_means()).expect("balanced");
    assert_eq!((anova.df_num, anova.df_den), (2.0, 12.0));
    close("F", anova.f, 28.700304737487926, 1e-12);
    close("p", anova.p, 2.6724388073321664e-05, 1e-9);

    let small = vec![
        vec![41.0, 40.2, 44.9],
        vec![38.5, 40.9, 45.3],
        vec![39.1, 39.8, 43.0],
    ];
    let anova = rm_anova(&small).expect("balanced");
    close("F", anova.f, 20.552529182879415, 1e-12);
    close("p", anova.p, 0.007864470439859739, 1e-9);
}

#[test]
fn the_anova_on_likert_answers_matches_statsmodels_and_friedman_matches_scipy() {
    let likert: Vec<Vec<f64>> = [
        [5, 6, 6],
        [4, 4, 6],
        [6, 5, 7],
        [3, 5, 5],
        [5, 5, 5],
        [4, 6, 7],
        [6, 6, 6],
    ]
    .iter()
    .map(|row| row.iter().map(|&v| f64::from(v)).collect())
    .collect();
    let anova = rm_anova(&likert).expect("balanced");
    close("F", anova.f, 5.083333333333326, 1e-12);
    close("p", anova.p, 0.02517011111574553, 1e-9);
    // Ties within rows (two of them whole rows) exercise the tie correction.
    let test = friedman(&likert).expect("three methods");
    assert_eq!(test.df, 2.0);
    close("χ²", test.statistic, 6.705882352941172, 1e-12);
    close("p", test.p, 0.034981316424350185, 1e-9);
}

#[test]
fn tukey_hsd_matches_scipy_on_the_per_participant_means() {
    let means = cell_means();
    let per_method: Vec<Vec<f64>> = (0..3)
        .map(|m| means.iter().map(|row| row[m]).collect())
        .collect();
    let groups: Vec<&[f64]> = per_method.iter().map(Vec::as_slice).collect();
    let pairs = tukey_hsd(&groups, 0.95).expect("three groups");
    let expected = [
        (
            0,
            1,
            -0.6471428571428532,
            0.8787737120126391,
            -4.045403955341328,
            2.751118241055621,
        ),
        (
            0,
            2,
            -4.117142857142852,
            0.01647085174593954,
            -7.515403955341327,
            -0.7188817589443777,
        ),
        (
            1,
            2,
            -3.469999999999999,
            0.044912026317038056,
            -6.868261098198474,
            -0.07173890180152442,
        ),
    ];
    assert_eq!(pairs.len(), expected.len());
    for (pair, (a, b, diff, p, low, high)) in pairs.iter().zip(expected) {
        assert_eq!((pair.a, pair.b), (a, b));
        close("difference", pair.difference, diff, 1e-12);
        // scipy integrates the studentized range its own way; both agree to far better than
        // any p-value is reported.
        close("p", pair.p, p, 1e-6);
        close("low", pair.ci.0, low, 1e-7);
        close("high", pair.ci.1, high, 1e-7);
    }
}

#[test]
fn tukey_kramer_for_unequal_groups_matches_scipy() {
    let (a, b, c) = (
        [1.1, 2.3, 1.9, 2.8].as_slice(),
        [3.0, 3.9, 2.7].as_slice(),
        [2.2, 1.4, 2.0, 2.6, 1.8].as_slice(),
    );
    let pairs = tukey_hsd(&[a, b, c], 0.95).expect("three groups");
    let expected = [
        (
            -1.1750000000000007,
            0.06640847891208812,
            -2.4320486570892976,
            0.08204865708929598,
        ),
        (
            0.02499999999999991,
            0.9977994341282048,
            -1.0790784885379705,
            1.1290784885379703,
        ),
        (
            1.2000000000000006,
            0.05035783869057542,
            -0.00196841462280517,
            2.4019684146228064,
        ),
    ];
    for (pair, (diff, p, low, high)) in pairs.iter().zip(expected) {
        close("difference", pair.difference, diff, 1e-12);
        close("p", pair.p, p, 1e-6);
        assert!((pair.ci.0 - low).abs() < 1e-7, "low {} vs {low}", pair.ci.0);
        assert!(
            (pair.ci.1 - high).abs() < 1e-7,
            "high {} vs {high}",
            pair.ci.1
        );
    }
}

#[test]
fn bad_designs_are_refused_with_the_reason() {
    assert!(matches!(
        rm_anova(&[vec![1.0, 2.0], vec![1.0]]),
        Err(Error::Unbalanced { subject: 1, .. })
    ));
    assert!(matches!(
        rm_anova(&[vec![1.0, f64::NAN], vec![1.0, 2.0]]),
        Err(Error::NonFinite { .. })
    ));
    assert!(matches!(
        rm_anova(&[vec![1.0, 2.0]]),
        Err(Error::TooFewObservations { .. })
    ));
    // Every subject shifts the methods by the same amount: no error left to test against.
    assert!(matches!(
        rm_anova(&[vec![1.0, 2.0], vec![3.0, 4.0]]),
        Err(Error::NoVariation { .. })
    ));
    assert!(matches!(
        friedman(&[vec![1.0, 2.0], vec![2.0, 1.0]]),
        Err(Error::TooFewGroups { needed: 3, .. })
    ));
    assert!(matches!(
        friedman(&[vec![4.0, 4.0, 4.0], vec![2.0, 2.0, 2.0]]),
        Err(Error::NoVariation { .. })
    ));
    assert!(matches!(
        tukey_hsd(&[&[1.0], &[2.0]], 0.95),
        Err(Error::TooFewObservations { .. })
    ));
}
