//! Daily dry-matter intake of sheep by physiological stage and body weight.
//!
//! Source: National Research Council (1985), *Nutrient Requirements of Sheep*, 6th revised
//! edition, National Academy Press, Table 1 "Daily Nutrient Requirements of Sheep", column
//! "Dry matter per animal, % body weight". Values between the tabulated body weights are
//! interpolated linearly; outside the table they are held at the nearest row (the table is
//! not extrapolated). `docs/ledger.md` lists which rows were checked against the published
//! page in this project and which are transcribed from the same table without that check.

use crate::config::Stage;

/// (body weight kg, dry matter % of body weight) rows of NRC (1985) Table 1 for a stage.
pub fn table(stage: Stage) -> &'static [(f64, f64)] {
    match stage {
        // Checked against the published page (50-90 kg).
        Stage::Maintenance => &[
            (50.0, 2.0),
            (60.0, 1.8),
            (70.0, 1.7),
            (80.0, 1.6),
            (90.0, 1.5),
        ],
        // Checked against the published page (50-90 kg).
        Stage::Flushing => &[
            (50.0, 3.2),
            (60.0, 2.8),
            (70.0, 2.6),
            (80.0, 2.4),
            (90.0, 2.2),
        ],
        // Checked against the published page (50-70 kg).
        Stage::EarlyGestation => &[(50.0, 2.4), (60.0, 2.2), (70.0, 2.0)],
        // Rows below: transcribed, not re-checked in this project (docs/ledger.md).
        Stage::LateGestation => &[
            (50.0, 3.4),
            (60.0, 3.0),
            (70.0, 2.7),
            (80.0, 2.5),
            (90.0, 2.3),
        ],
        Stage::EarlyLactationSingle => &[
            (50.0, 4.2),
            (60.0, 3.8),
            (70.0, 3.6),
            (80.0, 3.2),
            (90.0, 3.0),
        ],
        Stage::EarlyLactationTwins => &[
            (50.0, 4.8),
            (60.0, 4.3),
            (70.0, 4.0),
            (80.0, 3.8),
            (90.0, 3.6),
        ],
        Stage::ReplacementEweLamb => &[
            (30.0, 4.0),
            (40.0, 3.5),
            (50.0, 3.0),
            (60.0, 2.5),
            (70.0, 2.1),
        ],
        Stage::ReplacementRamLamb => &[(40.0, 4.5), (60.0, 4.0), (80.0, 3.5), (100.0, 3.0)],
        Stage::FinishingLamb => &[(30.0, 4.3), (40.0, 4.0), (50.0, 3.2)],
        Stage::EarlyWeanedLamb => &[(10.0, 5.0), (20.0, 5.0), (30.0, 4.7)],
    }
}

/// Dry matter intake as % of body weight for `stage` at `body_weight_kg`.
pub fn dm_pct_of_body_weight(stage: Stage, body_weight_kg: f64) -> f64 {
    let rows = table(stage);
    let (first, last) = (rows[0], rows[rows.len() - 1]);
    if body_weight_kg <= first.0 {
        return first.1;
    }
    if body_weight_kg >= last.0 {
        return last.1;
    }
    for w in rows.windows(2) {
        let ((x0, y0), (x1, y1)) = (w[0], w[1]);
        if body_weight_kg <= x1 {
            return y0 + (y1 - y0) * (body_weight_kg - x0) / (x1 - x0);
        }
    }
    last.1
}

/// Daily dry-matter intake, kg.
pub fn dm_kg_per_day(stage: Stage, body_weight_kg: f64) -> f64 {
    body_weight_kg * dm_pct_of_body_weight(stage, body_weight_kg) / 100.0
}

/// Daily allowance as fed, g: the pellet share of the dry-matter intake divided by the feed's
/// dry-matter fraction.
pub fn as_fed_g_per_day(
    stage: Stage,
    body_weight_kg: f64,
    pellet_share: f64,
    dry_matter_frac: f64,
) -> f64 {
    dm_kg_per_day(stage, body_weight_kg) * 1000.0 * pellet_share / dry_matter_frac
}

/// How many times the table's highest intake ([`highest_dm_pct`]) an explicit daily
/// allowance may come to before the station file's check refuses it
/// ([`most_eaten_g_per_day`]).
///
/// Sheep eat about 1 to 6 % of their body weight as dry matter a day; the table's rows run
/// from 1.5 % to 5.0 %. Twice the table's highest figure, whatever the animal's stage, is
/// more than any sheep eats, with room for an allowance set above the table on purpose (a
/// ewe left at `maintenance`, 2.0 %, while she nurses twins, 4.8 %, still passes), and well
/// below the slips the bound is there to catch: kilograms written as grams (× 1000) or a
/// digit too many (× 10: the 15.2 kg early-weaned lamb's 820 g written 8200 g is refused
/// against its 1640 g).
pub const MOST_EATEN_FACTOR: f64 = 2.0;

/// The table's highest dry-matter intake, % of body weight, over every stage and weight
/// (5.0: early-weaned lambs).
pub fn highest_dm_pct() -> f64 {
    Stage::ALL
        .iter()
        .flat_map(|&st| table(st))
        .map(|r| r.1)
        .fold(0.0, f64::max)
}

/// The most a sheep of `body_weight_kg` is taken to eat in a day, g as fed:
/// [`MOST_EATEN_FACTOR`] times the table's highest intake ([`highest_dm_pct`] of its body
/// weight, whatever its stage), all of it feed of `dry_matter_frac`. An explicit allowance
/// above it is a typo, not a ration: the allowance then limits nothing.
pub fn most_eaten_g_per_day(body_weight_kg: f64, dry_matter_frac: f64) -> f64 {
    MOST_EATEN_FACTOR * body_weight_kg * highest_dm_pct() / 100.0 * 1000.0 / dry_matter_frac
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tables_are_sorted_by_weight_and_plausible() {
        for st in Stage::ALL {
            let t = table(st);
            assert!(!t.is_empty());
            for w in t.windows(2) {
                assert!(w[0].0 < w[1].0, "{st:?} not sorted");
            }
            // Sheep eat between about 1 and 6 % of body weight as dry matter.
            assert!(t.iter().all(|r| (1.0..=6.0).contains(&r.1)), "{st:?}");
        }
    }

    #[test]
    fn interpolates_between_rows_and_holds_at_the_ends() {
        // The row values themselves (NRC 1985: 60 kg ewe at maintenance, 1.1 kg DM = 1.8 %).
        assert_eq!(dm_pct_of_body_weight(Stage::Maintenance, 60.0), 1.8);
        // Halfway between 50 kg (2.0 %) and 60 kg (1.8 %).
        assert!((dm_pct_of_body_weight(Stage::Maintenance, 55.0) - 1.9).abs() < 1e-12);
        assert_eq!(dm_pct_of_body_weight(Stage::Maintenance, 40.0), 2.0);
        assert_eq!(dm_pct_of_body_weight(Stage::Maintenance, 120.0), 1.5);
        // The kg/day form reproduces the table's "kg per animal" column within its rounding
        // (0.05 kg): 50 kg → 1.0 kg, 70 kg → 1.2 kg, 90 kg → 1.4 kg.
        for (bw, kg) in [(50.0, 1.0), (70.0, 1.2), (90.0, 1.4)] {
            assert!(
                (dm_kg_per_day(Stage::Maintenance, bw) - kg).abs() < 0.05,
                "{bw}"
            );
        }
        // Flushing: 50 kg → 1.6 kg, 90 kg → 2.0 kg.
        for (bw, kg) in [(50.0, 1.6), (90.0, 2.0)] {
            assert!(
                (dm_kg_per_day(Stage::Flushing, bw) - kg).abs() < 0.05,
                "{bw}"
            );
        }
    }

    #[test]
    fn the_most_eaten_is_twice_the_tables_highest_intake() {
        assert_eq!(highest_dm_pct(), 5.0);
        // 15.2 kg: 2 × 5 % = 1.52 kg dry matter, 1639.7 g as fed at 92.7 %; the table's own
        // figure for an early-weaned lamb of that weight is half of it.
        let most = most_eaten_g_per_day(15.2, 0.927);
        assert!((most - 1639.7).abs() < 0.1, "{most}");
        let table = as_fed_g_per_day(Stage::EarlyWeanedLamb, 15.2, 1.0, 0.927);
        assert!((most - 2.0 * table).abs() < 1e-9, "{table}");
        // Every stage's table figure at every weight is below it.
        for st in Stage::ALL {
            for bw in [5.0, 15.2, 51.3, 120.0] {
                assert!(as_fed_g_per_day(st, bw, 1.0, 0.9) < most_eaten_g_per_day(bw, 0.9));
            }
        }
    }

    #[test]
    fn as_fed_divides_by_dry_matter() {
        // 51.3 kg ewe at maintenance: 51.3 × (2.0 − 0.2·0.13) % = 1.0127 kg DM;
        // all of it as pellets of 92.7 % DM → 1092.4 g as fed.
        let g = as_fed_g_per_day(Stage::Maintenance, 51.3, 1.0, 0.927);
        let expect = 51.3 * (2.0 - 0.2 * 0.13) / 100.0 * 1000.0 / 0.927;
        assert!((g - expect).abs() < 1e-9);
        assert!((g - 1092.4).abs() < 0.1, "{g}");
        // Half of the dry matter from pellets halves the allowance.
        let half = as_fed_g_per_day(Stage::Maintenance, 51.3, 0.5, 0.927);
        assert!((half * 2.0 - g).abs() < 1e-9);
    }
}
