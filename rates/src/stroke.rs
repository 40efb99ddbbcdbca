//! The feed model: how much feed a timed opening dispenses once the baffle's motion is taken
//! into account.
//!
//! A feed is three phases: the servo lifts the baffle from closed to the opening (a
//! trapezoidal move), holds it for `hold_s`, and lowers it again. Feed flows during all three:
//! while the baffle moves, at the rate of the momentary gap. The seed warns that the stroke
//! time must be excluded from the timed hold; [`plan_feed`] does that by integrating the rate
//! curve over the motion profile:
//!
//! `hold = (ration - m_open - m_close) / rate(opening)`.
//!
//! A move's mass is integrated by Simpson's rule on 0.1 ms panels, at most
//! [`MAX_PANELS`] of them: any move of up to 2 s (every move of a station's limits: 40 mm at
//! 200 mm/s is 0.25 s) is integrated exactly as before, and a slower one in a bounded number
//! of rate evaluations with the relative accuracy of a 2 s move. [`check_stroke`] refuses
//! limits under which one stroke would take longer than [`MAX_STROKE_S`].

use crate::RateCurve;

/// Most Simpson panels one move is integrated on (even).
pub const MAX_PANELS: usize = 20_000;

/// Longest stroke (one move from closed to an opening) a feed model accepts, s: a baffle that
/// needs more than a minute to open is not a feeder's servo but a unit mistake in its limits.
pub const MAX_STROKE_S: f64 = 60.0;

/// Servo motion limits, in baffle millimetres.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MotionLimits {
    /// Cruise speed, mm/s.
    pub speed_mm_per_s: f64,
    /// Acceleration and deceleration, mm/s².
    pub accel_mm_per_s2: f64,
}

/// A point-to-point trapezoidal (or triangular, when short) move.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TrapezoidMove {
    pub from_mm: f64,
    pub to_mm: f64,
    /// Peak speed actually reached.
    v_peak: f64,
    accel: f64,
    t_acc: f64,
    t_cruise: f64,
}

impl TrapezoidMove {
    /// Plans a move under the given limits. Non-positive limits give an instantaneous move.
    pub fn new(from_mm: f64, to_mm: f64, limits: MotionLimits) -> Self {
        let d = (to_mm - from_mm).abs();
        let (v, a) = (limits.speed_mm_per_s, limits.accel_mm_per_s2);
        if d == 0.0 || v <= 0.0 || a <= 0.0 {
            return TrapezoidMove {
                from_mm,
                to_mm,
                v_peak: 0.0,
                accel: a.max(0.0),
                t_acc: 0.0,
                t_cruise: 0.0,
            };
        }
        let d_acc = v * v / a;
        let (v_peak, t_acc, t_cruise) = if d_acc >= d {
            let vp = (d * a).sqrt();
            (vp, vp / a, 0.0)
        } else {
            (v, v / a, (d - d_acc) / v)
        };
        TrapezoidMove {
            from_mm,
            to_mm,
            v_peak,
            accel: a,
            t_acc,
            t_cruise,
        }
    }

    /// Total duration, s.
    pub fn duration_s(&self) -> f64 {
        2.0 * self.t_acc + self.t_cruise
    }

    /// Position at time `t` after the start (clamped to the move).
    pub fn position_mm(&self, t: f64) -> f64 {
        let dir = (self.to_mm - self.from_mm).signum();
        let total = self.duration_s();
        if t <= 0.0 {
            return self.from_mm;
        }
        if t >= total {
            return self.to_mm;
        }
        let s = if t < self.t_acc {
            0.5 * self.accel * t * t
        } else if t < self.t_acc + self.t_cruise {
            0.5 * self.accel * self.t_acc * self.t_acc + self.v_peak * (t - self.t_acc)
        } else {
            let tr = total - t;
            (self.to_mm - self.from_mm).abs() - 0.5 * self.accel * tr * tr
        };
        self.from_mm + dir * s
    }

    /// Feed mass that flows during the move, g: the integral of the rate over the gap,
    /// by composite Simpson's rule on 0.1 ms panels (the profile is piecewise quadratic, so
    /// the error is far below a milligram), at most [`MAX_PANELS`] of them for moves longer
    /// than 2 s.
    pub fn mass_g(&self, curve: &RateCurve) -> f64 {
        integrate(self.duration_s(), |t| {
            curve.rate_g_per_s(self.position_mm(t))
        })
    }
}

fn integrate(total: f64, f: impl Fn(f64) -> f64) -> f64 {
    if total <= 0.0 {
        return 0.0;
    }
    // 0.1 ms panels, capped: a move of 2800 s (28 mm at 0.01 mm/s) would otherwise take
    // 28 million evaluations.
    simpson(
        total,
        (total / 1e-4).ceil().min(MAX_PANELS as f64) as usize,
        f,
    )
}

/// Composite Simpson's rule over `[0, total]` on `panels` panels (made even, at least 2).
fn simpson(total: f64, panels: usize, f: impl Fn(f64) -> f64) -> f64 {
    let n = panels.max(2).next_multiple_of(2);
    let h = total / n as f64;
    let mut sum = f(0.0) + f(total);
    for i in 1..n {
        let w = if i % 2 == 1 { 4.0 } else { 2.0 };
        sum += w * f(i as f64 * h);
    }
    sum * h / 3.0
}

/// Checks that one stroke from `closed_mm` to `opening_mm` under `limits` takes at most
/// [`MAX_STROKE_S`]; returns its duration, s.
pub fn check_stroke(
    limits: MotionLimits,
    closed_mm: f64,
    opening_mm: f64,
) -> Result<f64, PlanError> {
    let (v, a) = (limits.speed_mm_per_s, limits.accel_mm_per_s2);
    if !(v.is_finite() && v > 0.0 && a.is_finite() && a > 0.0) {
        return Err(PlanError::BadLimits {
            speed_mm_per_s: v,
            accel_mm_per_s2: a,
        });
    }
    let t = TrapezoidMove::new(closed_mm, opening_mm, limits).duration_s();
    if t > MAX_STROKE_S {
        return Err(PlanError::StrokeTooLong {
            opening_mm,
            stroke_s: t,
            speed_mm_per_s: v,
            accel_mm_per_s2: a,
        });
    }
    Ok(t)
}

/// Why a ration cannot be dispensed by a timed feed.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PlanError {
    #[error(
        "servo limits must be positive and finite (speed {speed_mm_per_s} mm/s, acceleration \
         {accel_mm_per_s2} mm/s²)"
    )]
    BadLimits {
        speed_mm_per_s: f64,
        accel_mm_per_s2: f64,
    },
    #[error(
        "servo limits of {speed_mm_per_s} mm/s and {accel_mm_per_s2} mm/s² take {stroke_s:.0} s \
         to open to {opening_mm} mm, more than the {MAX_STROKE_S} s a feed's stroke may take \
         (a unit mistake? the station's limits are of the order of 200 mm/s and 4000 mm/s²)"
    )]
    StrokeTooLong {
        opening_mm: f64,
        stroke_s: f64,
        speed_mm_per_s: f64,
        accel_mm_per_s2: f64,
    },
    #[error("opening {opening_mm} mm gives no flow (zero-flow gap {zero_gap_mm:.1} mm)")]
    NoFlow { opening_mm: f64, zero_gap_mm: f64 },
    #[error(
        "ration {ration_g:.1} g is below the {stroke_g:.1} g that flows during the stroke alone"
    )]
    RationBelowStroke { ration_g: f64, stroke_g: f64 },
    #[error("ration {ration_g} g is not a finite mass")]
    RationNotFinite { ration_g: f64 },
}

/// A timed feed: the moves and the hold that together dispense the ration.
#[derive(Debug, Clone, PartialEq)]
pub struct FeedPlan {
    pub opening_mm: f64,
    pub open_move: TrapezoidMove,
    pub close_move: TrapezoidMove,
    /// Rate at the full opening, g/s.
    pub rate_g_per_s: f64,
    /// Mass flowing while opening and closing, g.
    pub stroke_g: f64,
    /// Time to hold the baffle at the opening, s.
    pub hold_s: f64,
    /// Mass the model predicts for the whole feed, g.
    pub predicted_g: f64,
}

/// Plans a feed whose stroke mass is excluded from the hold.
pub fn plan_feed(
    curve: &RateCurve,
    limits: MotionLimits,
    closed_mm: f64,
    opening_mm: f64,
    ration_g: f64,
) -> Result<FeedPlan, PlanError> {
    // A NaN ration passed the stroke check (`<` is false) and an infinite one gave an
    // infinite hold: both are refused here, not only by the program's own checks.
    if !ration_g.is_finite() {
        return Err(PlanError::RationNotFinite { ration_g });
    }
    let rate = curve.rate_g_per_s(opening_mm);
    if rate <= 0.0 {
        return Err(PlanError::NoFlow {
            opening_mm,
            zero_gap_mm: curve.zero_gap_mm(),
        });
    }
    let open_move = TrapezoidMove::new(closed_mm, opening_mm, limits);
    let close_move = TrapezoidMove::new(opening_mm, closed_mm, limits);
    let stroke_g = open_move.mass_g(curve) + close_move.mass_g(curve);
    if ration_g < stroke_g {
        return Err(PlanError::RationBelowStroke { ration_g, stroke_g });
    }
    let hold_s = (ration_g - stroke_g) / rate;
    Ok(FeedPlan {
        opening_mm,
        open_move,
        close_move,
        rate_g_per_s: rate,
        stroke_g,
        hold_s,
        predicted_g: stroke_g + rate * hold_s,
    })
}

/// Mass the model predicts for a given hold (used by replays and by the validation baseline).
pub fn predicted_mass_g(
    curve: &RateCurve,
    limits: MotionLimits,
    closed_mm: f64,
    opening_mm: f64,
    hold_s: f64,
) -> f64 {
    let open_move = TrapezoidMove::new(closed_mm, opening_mm, limits);
    let close_move = TrapezoidMove::new(opening_mm, closed_mm, limits);
    open_move.mass_g(curve)
        + curve.rate_g_per_s(opening_mm) * hold_s.max(0.0)
        + close_move.mass_g(curve)
}

#[cfg(test)]
mod tests {
    use super::*;

    const LIM: MotionLimits = MotionLimits {
        speed_mm_per_s: 200.0,
        accel_mm_per_s2: 4000.0,
    };

    #[test]
    fn trapezoid_kinematics() {
        let m = TrapezoidMove::new(0.0, 28.0, LIM);
        // 5 mm to accelerate, 5 to decelerate, 18 mm cruise at 200 mm/s.
        assert!((m.duration_s() - (0.05 + 0.05 + 18.0 / 200.0)).abs() < 1e-12);
        assert!((m.position_mm(0.05) - 5.0).abs() < 1e-12);
        assert!((m.position_mm(m.duration_s()) - 28.0).abs() < 1e-12);
        let short = TrapezoidMove::new(10.0, 8.0, LIM);
        // Triangular: 1 mm each half, peak sqrt(2*4000*1)... t = 2*sqrt(d/a).
        assert!((short.duration_s() - 2.0 * (2.0f64 / 4000.0).sqrt()).abs() < 1e-12);
        assert!((short.position_mm(short.duration_s() / 2.0) - 9.0).abs() < 1e-9);
    }

    #[test]
    fn constant_rate_stroke_mass_is_rate_times_time_above_gap() {
        // A flat curve (1000 g/s above a 0 gap, two equal points) makes the stroke mass
        // exactly 1000 g/s times the move's duration.
        let curve = RateCurve::with_zero_gap(vec![(1e-9, 1000.0), (40.0, 1000.0)], 0.0).unwrap();
        let m = TrapezoidMove::new(0.0, 28.0, LIM);
        // The rate jumps from 0 to 1000 g/s at t = 0; Simpson's rule on 0.1 ms panels misses
        // at most rate * h / 3 = 0.033 g of that step.
        assert!((m.mass_g(&curve) - 1000.0 * m.duration_s()).abs() < 0.05);
    }

    /// The integration before the panel cap: 0.1 ms panels without a bound.
    fn integrate_uncapped(total: f64, f: impl Fn(f64) -> f64) -> f64 {
        simpson(total, (total / 1e-4).ceil() as usize, f)
    }

    #[test]
    fn the_panel_cap_leaves_the_shipped_limits_unchanged_and_bounds_slow_moves() {
        let table = crate::RateTable::paper();
        // The shipped limits (config/*.toml: 200 mm/s, 4000 mm/s²) at every tabulated
        // opening and the full travel: the same mass to 1e-9 relative (in fact bit for bit,
        // the panel count is the same).
        for class in ["A", "B", "C"] {
            let curve = table.curve(class, 63.0).unwrap();
            for h in [26.0, 28.0, 30.0, 32.0, 40.0] {
                for m in [
                    TrapezoidMove::new(0.0, h, LIM),
                    TrapezoidMove::new(h, 0.0, LIM),
                ] {
                    let old = integrate_uncapped(m.duration_s(), |t| {
                        curve.rate_g_per_s(m.position_mm(t))
                    });
                    let new = m.mass_g(&curve);
                    assert!(
                        (new - old).abs() <= 1e-9 * old.abs(),
                        "{class} {h}: {new} vs {old}"
                    );
                }
            }
        }
        // 28 mm at 0.01 mm/s is a 2800 s move: a bounded number of evaluations. The flat
        // curve's rate jumps from 0 to 1000 g/s at the start, which Simpson's rule misses by
        // rate·h/3, i.e. 1/(3·MAX_PANELS) of the mass; the paper's curve, continuous from
        // its zero gap, is within 1e-6 of a 40-times finer integration.
        let slow = MotionLimits {
            speed_mm_per_s: 0.01,
            accel_mm_per_s2: 0.01,
        };
        let m = TrapezoidMove::new(0.0, 28.0, slow);
        assert!(m.duration_s() > 2000.0);
        let calls = std::cell::Cell::new(0usize);
        let flat = RateCurve::with_zero_gap(vec![(1e-9, 1000.0), (40.0, 1000.0)], 0.0).unwrap();
        let mass = integrate(m.duration_s(), |t| {
            calls.set(calls.get() + 1);
            flat.rate_g_per_s(m.position_mm(t))
        });
        assert!(calls.get() <= MAX_PANELS + 1, "{} evaluations", calls.get());
        let exact = 1000.0 * m.duration_s();
        let jump = 1.0 / (3.0 * MAX_PANELS as f64);
        assert!(
            (mass - exact).abs() <= 1.01 * jump * exact,
            "{mass} vs {exact}"
        );
        let curve = table.curve("A", 63.0).unwrap();
        let got = m.mass_g(&curve);
        let n = 40 * MAX_PANELS;
        let h = m.duration_s() / n as f64;
        let f = |t: f64| curve.rate_g_per_s(m.position_mm(t));
        let mut fine = f(0.0) + f(m.duration_s());
        for i in 1..n {
            fine += if i % 2 == 1 { 4.0 } else { 2.0 } * f(i as f64 * h);
        }
        fine *= h / 3.0;
        assert!((got - fine).abs() <= 1e-6 * fine, "{got} vs {fine}");
    }

    #[test]
    fn limits_whose_stroke_takes_over_a_minute_are_refused() {
        assert!((check_stroke(LIM, 0.0, 28.0).unwrap() - 0.19).abs() < 1e-12);
        for (v, a) in [(0.2, 4000.0), (0.01, 4000.0), (200.0, 0.01)] {
            let lim = MotionLimits {
                speed_mm_per_s: v,
                accel_mm_per_s2: a,
            };
            let e = check_stroke(lim, 0.0, 28.0).unwrap_err();
            assert!(matches!(e, PlanError::StrokeTooLong { .. }), "{e}");
            assert!(e.to_string().contains("more than the 60 s"), "{e}");
        }
        let e = check_stroke(
            MotionLimits {
                speed_mm_per_s: f64::NAN,
                accel_mm_per_s2: 1.0,
            },
            0.0,
            28.0,
        )
        .unwrap_err();
        assert!(matches!(e, PlanError::BadLimits { .. }), "{e}");
    }

    #[test]
    fn plan_excludes_stroke_and_predicts_the_ration() {
        let curve =
            RateCurve::new(vec![(26.0, 544.3), (28.0, 625.3), (30.0, 785.1)], None).unwrap();
        let p = plan_feed(&curve, LIM, 0.0, 28.0, 300.0).unwrap();
        assert!(p.stroke_g > 0.0);
        assert!((p.predicted_g - 300.0).abs() < 1e-9);
        // The naive hold ration/rate overfeeds by exactly the stroke mass less the mass the
        // hold loses: check the model against itself via predicted_mass_g.
        let naive = predicted_mass_g(&curve, LIM, 0.0, 28.0, 300.0 / p.rate_g_per_s);
        assert!(naive > 300.0 + 0.5 * p.stroke_g);
        let e = plan_feed(&curve, LIM, 0.0, 28.0, 10.0).unwrap_err();
        assert!(matches!(e, PlanError::RationBelowStroke { .. }));
    }

    /// A ration that is not a finite mass is refused: NaN passed the stroke check and gave a
    /// NaN hold, infinity an infinite one, both as `Ok` plans.
    #[test]
    fn a_ration_that_is_not_finite_is_refused() {
        let curve =
            RateCurve::new(vec![(26.0, 544.3), (28.0, 625.3), (30.0, 785.1)], None).unwrap();
        for g in [f64::NAN, f64::INFINITY, f64::NEG_INFINITY] {
            let e = plan_feed(&curve, LIM, 0.0, 28.0, g).unwrap_err();
            assert!(matches!(e, PlanError::RationNotFinite { .. }), "{g}: {e}");
        }
    }
}
