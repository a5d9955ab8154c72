//! The paper's protocol (section II-E): pump off, constant speed tuned per patient to the CO/MAP box,
//! controller from `t_control`, scenario at `t_scenario` (inside the schedule), end at `t_end`.
//!
//! Speed tuning [ASSUMED procedure, model-reference 7.1]: simulate the pump-off phase once, then for
//! each candidate speed continue from that state to `t_control` and take CO and MAP as the means of
//! the last five beats. Candidates: a 100 rpm grid over the clinical range, then +/-50 and +/-25 rpm
//! around the best. Selection: inside the box, the one closest to the target point (distance with
//! CO in units of 1 L/min and MAP in units of 10 mmHg); if none is inside, the one nearest the box
//! in the same units, flagged `in_box = false`. With a `preload_band` (the clinical tuning, issue 36:
//! 3-15 mmHg), speeds inside the box whose preload lies in the band come first, and among them the
//! one whose preload is nearest the band's centre (the most margin to suction and to congestion),
//! then the closest to the target point; a patient with no such speed is not eligible for the test
//! cohort and is replaced by the caller (`lvadcore.screening`), so the band never trades the box
//! away [ASSUMED, beyond the paper: docs/model.md, assumption 23].

use crate::beats::Beat;
use crate::control::Controller;
use crate::error::{Error, Result};
use crate::params::Params;
use crate::pump::{SPEED_MAX_RPM, SPEED_MIN_RPM};
use crate::schedule::Schedule;
use crate::sim::{
    simulate, simulate_from, SampleObs, SimConfig, SimOutput, SpeedProgram, SpeedSource, Start,
};

/// Protocol times and the tuning box.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Protocol {
    pub t_pump_on: f64,
    pub t_control: f64,
    pub t_end: f64,
    pub co_range: (f64, f64),
    pub map_range: (f64, f64),
    pub target: (f64, f64),
    pub grid_step: f64,
    /// Preload band (mmHg) preferred among the speeds inside the box (the clinical tuning);
    /// `None` is the paper's printed rule (CO/MAP only).
    pub preload_band: Option<(f64, f64)>,
}

impl Default for Protocol {
    fn default() -> Self {
        Protocol {
            t_pump_on: 25.0,
            t_control: 50.0,
            t_end: 120.0,
            co_range: (4.0, 6.0),
            map_range: (70.0, 90.0),
            target: (5.0, 80.0),
            grid_step: 100.0,
            preload_band: None,
        }
    }
}

impl Protocol {
    pub fn validate(&self) -> Result<()> {
        let times = [
            ("t_pump_on", self.t_pump_on),
            ("t_control", self.t_control),
            ("t_end", self.t_end),
        ];
        for (name, v) in times {
            if !v.is_finite() || v < 0.0 {
                return Err(Error::invalid(name, v, "finite, >= 0 s"));
            }
        }
        if self.t_control - self.t_pump_on < 5.0 {
            return Err(Error::invalid(
                "t_control",
                self.t_control,
                format!(
                    "at least 5 s after t_pump_on = {} s (five beats for tuning)",
                    self.t_pump_on
                ),
            ));
        }
        if self.t_end <= self.t_control {
            return Err(Error::invalid(
                "t_end",
                self.t_end,
                format!("> t_control = {} s", self.t_control),
            ));
        }
        if !(self.grid_step.is_finite() && (10.0..=1000.0).contains(&self.grid_step)) {
            return Err(Error::invalid(
                "grid_step",
                self.grid_step,
                "finite, 10 <= step <= 1000 rpm",
            ));
        }
        if let Some((lo, hi)) = self.preload_band {
            if !(lo.is_finite() && hi.is_finite() && lo < hi) {
                return Err(Error::invalid(
                    "preload_band",
                    lo,
                    "finite lower < upper bound, mmHg",
                ));
            }
        }
        for (name, (lo, hi)) in [("co_range", self.co_range), ("map_range", self.map_range)] {
            if !(lo.is_finite() && hi.is_finite() && lo < hi) {
                return Err(Error::invalid(name, lo, "finite lower < upper bound"));
            }
        }
        Ok(())
    }

    /// Normalised distance of (co, map) to the target point, and to the box (0 inside).
    fn distances(&self, co: f64, map: f64) -> (f64, f64) {
        let dt =
            (((co - self.target.0) / 1.0).powi(2) + ((map - self.target.1) / 10.0).powi(2)).sqrt();
        let dx = (self.co_range.0 - co).max(co - self.co_range.1).max(0.0);
        let dy = ((self.map_range.0 - map)
            .max(map - self.map_range.1)
            .max(0.0))
            / 10.0;
        (dt, (dx * dx + dy * dy).sqrt())
    }

    /// The tuning's sort key of a candidate (lower is better; compared lexicographically).
    fn rank(&self, k: &Candidate) -> [f64; 4] {
        let (dt, db) = self.distances(k.co, k.map);
        match self.preload_band {
            _ if db > 0.0 => [2.0, db, 0.0, 0.0],
            // The clinical tuning, inside the box: in the band first (else nearest to it), then the
            // preload nearest the band's centre (the most margin to both edges), then the paper's
            // closest-to-target rule.
            Some((lo, hi)) => {
                let dp = (lo - k.preload).max(k.preload - hi).max(0.0);
                let centre = (k.preload - 0.5 * (lo + hi)).abs();
                [if dp > 0.0 { 1.0 } else { 0.0 }, dp, centre, dt]
            }
            None => [0.0, dt, 0.0, 0.0],
        }
    }
}

/// One tuning candidate.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Candidate {
    pub speed: f64,
    pub co: f64,
    pub map: f64,
    /// Mean preload of the last five beats, mmHg.
    pub preload: f64,
}

/// Result of the speed tuning.
#[derive(Debug, Clone, PartialEq)]
pub struct Tuning {
    pub speed: f64,
    pub co: f64,
    pub map: f64,
    pub in_box: bool,
    pub candidates: Vec<Candidate>,
}

fn mean_last(beats: &[Beat], n: usize, f: impl Fn(&Beat) -> f64) -> f64 {
    let k = n.min(beats.len()).max(1);
    beats[beats.len().saturating_sub(k)..]
        .iter()
        .map(f)
        .sum::<f64>()
        / k as f64
}

/// Tune the constant speed of the protocol for one patient.
pub fn tune_speed(
    params: &Params,
    schedule: &Schedule,
    cfg: &SimConfig,
    protocol: &Protocol,
) -> Result<Tuning> {
    protocol.validate()?;
    let off_cfg = SimConfig {
        duration: protocol.t_pump_on.max(1.0 / cfg.fs),
        ..*cfg
    };
    let off = simulate(
        params,
        schedule,
        &off_cfg,
        &mut SpeedProgram::constant(0.0)?,
    )?;
    let start = Start {
        t: off_cfg.duration,
        x: off.final_state,
    };
    let on_cfg = SimConfig {
        duration: protocol.t_control - off_cfg.duration,
        ..*cfg
    };
    let eval = |speed: f64| -> Result<Candidate> {
        let out = simulate_from(
            params,
            schedule,
            &on_cfg,
            &mut SpeedProgram::constant(speed)?,
            Some(start),
        )?;
        if out.beats.len() < 5 {
            return Err(Error::Simulation {
                time_s: protocol.t_control,
                message: "fewer than 5 beats while tuning".into(),
            });
        }
        Ok(Candidate {
            speed,
            co: mean_last(&out.beats, 5, |b| b.co),
            map: mean_last(&out.beats, 5, |b| b.map),
            preload: mean_last(&out.beats, 5, |b| b.preload),
        })
    };
    let mut candidates = Vec::new();
    let mut s = SPEED_MIN_RPM;
    while s <= SPEED_MAX_RPM + 1e-9 {
        candidates.push(eval(s)?);
        s += protocol.grid_step;
    }
    let pick = |c: &[Candidate]| -> Candidate {
        *c.iter()
            .min_by(|a, b| {
                protocol
                    .rank(a)
                    .partial_cmp(&protocol.rank(b))
                    .unwrap_or(std::cmp::Ordering::Equal)
            })
            .unwrap_or(&c[0])
    };
    let mut best = pick(&candidates);
    for delta in [protocol.grid_step / 2.0, protocol.grid_step / 4.0] {
        for s in [best.speed - delta, best.speed + delta] {
            if (SPEED_MIN_RPM..=SPEED_MAX_RPM).contains(&s)
                && !candidates.iter().any(|c| (c.speed - s).abs() < 1e-9)
            {
                candidates.push(eval(s)?);
            }
        }
        best = pick(&candidates);
    }
    let in_box = protocol.distances(best.co, best.map).1 == 0.0;
    candidates.sort_by(|a, b| a.speed.total_cmp(&b.speed));
    Ok(Tuning {
        speed: best.speed,
        co: best.co,
        map: best.map,
        in_box,
        candidates,
    })
}

/// The protocol's speed source: off, tuned constant, then the controller (limited to the range).
pub struct ProtocolSpeed<'a> {
    protocol: Protocol,
    tuned: f64,
    controller: &'a mut dyn Controller,
    started: bool,
    recent: Vec<f64>,
    applied: f64,
    /// Target preload: the mean of the last 5 beats before the controller starts, mmHg.
    pub target_preload: f64,
    /// Commands outside the range that were limited.
    pub limited: u64,
}

impl<'a> ProtocolSpeed<'a> {
    pub fn new(protocol: Protocol, tuned: f64, controller: &'a mut dyn Controller) -> Self {
        ProtocolSpeed {
            protocol,
            tuned,
            controller,
            started: false,
            recent: Vec::with_capacity(8),
            applied: 0.0,
            target_preload: f64::NAN,
            limited: 0,
        }
    }
}

impl SpeedSource for ProtocolSpeed<'_> {
    fn speed(&mut self, obs: &SampleObs<'_>) -> f64 {
        let eps = 1e-9;
        self.controller.observe(obs);
        if obs.t + eps < self.protocol.t_control {
            if let Some(b) = obs.new_beat {
                if self.recent.len() == 5 {
                    self.recent.remove(0);
                }
                self.recent.push(b.preload);
            }
            self.applied = if obs.t + eps < self.protocol.t_pump_on {
                0.0
            } else {
                self.tuned
            };
            return self.applied;
        }
        if !self.started {
            self.started = true;
            self.target_preload = self.recent.iter().sum::<f64>() / self.recent.len().max(1) as f64;
            self.controller
                .start(obs.t, self.applied, self.target_preload);
        }
        let cmd = self.controller.update(obs, self.applied);
        let lim = if cmd.is_finite() {
            cmd.clamp(SPEED_MIN_RPM, SPEED_MAX_RPM)
        } else {
            self.applied
        };
        if lim.to_bits() != cmd.to_bits() {
            self.limited += 1;
        }
        self.applied = lim;
        lim
    }
}

/// Everything one protocol run produces.
#[derive(Debug, Clone)]
pub struct ProtocolOutput {
    pub sim: SimOutput,
    pub tuning: Tuning,
    pub target_preload: f64,
    pub limited: u64,
    pub controller: &'static str,
}

/// Run the whole protocol for one patient and scenario.
pub fn run_protocol(
    params: &Params,
    schedule: &Schedule,
    cfg: &SimConfig,
    protocol: &Protocol,
    controller: &mut dyn Controller,
    tuning: Option<Tuning>,
) -> Result<ProtocolOutput> {
    protocol.validate()?;
    let tuning = match tuning {
        Some(t) => t,
        None => tune_speed(params, schedule, cfg, protocol)?,
    };
    let name = controller.name();
    let mut source = ProtocolSpeed::new(*protocol, tuning.speed, controller);
    let run_cfg = SimConfig {
        duration: protocol.t_end,
        ..*cfg
    };
    let sim = simulate(params, schedule, &run_cfg, &mut source)?;
    Ok(ProtocolOutput {
        sim,
        target_preload: source.target_preload,
        limited: source.limited,
        tuning,
        controller: name,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cand(speed: f64, co: f64, map: f64, preload: f64) -> Candidate {
        Candidate {
            speed,
            co,
            map,
            preload,
        }
    }

    /// The index of the candidate the rule picks.
    fn best(p: &Protocol, c: &[Candidate]) -> usize {
        (0..c.len())
            .min_by(|&a, &b| p.rank(&c[a]).partial_cmp(&p.rank(&c[b])).unwrap())
            .unwrap()
    }

    /// A congested patient: inside the box preload is above 16 mmHg at every speed; a faster
    /// speed outside the box (CO above 6 L/min) brings it into the band.
    fn congested() -> Vec<Candidate> {
        vec![
            cand(2200.0, 4.2, 72.0, 27.0),
            cand(2400.0, 5.0, 80.0, 22.0), // closest to the target point
            cand(2600.0, 5.8, 86.0, 18.0), // in the box, nearest to the band
            cand(2800.0, 6.4, 91.0, 14.0), // in the band, 0.4 L/min and 1 mmHg outside the box
            cand(3000.0, 7.0, 95.0, 10.0), // in the band, further outside the box
        ]
    }

    #[test]
    fn paper_rule_is_the_closest_to_target_inside_the_box() {
        assert_eq!(best(&Protocol::default(), &congested()), 1);
    }

    #[test]
    fn band_inside_the_box_prefers_the_nearest_to_the_band() {
        let p = Protocol {
            preload_band: Some((4.0, 16.0)),
            ..Protocol::default()
        };
        assert_eq!(best(&p, &congested()), 2);
    }

    #[test]
    fn band_inside_the_box_prefers_the_band_centre_then_the_target_point() {
        let p = Protocol {
            preload_band: Some((3.0, 15.0)),
            ..Protocol::default()
        };
        // Two speeds in the box and the band: the preload nearer 9 mmHg wins, though the other
        // is closer to the target point (5, 80).
        let mut c = congested();
        c.push(cand(2500.0, 5.0, 80.0, 14.0));
        c.push(cand(2550.0, 5.6, 85.0, 11.0));
        assert_eq!(best(&p, &c), 6);
        // Equal margins: the closer to the target point.
        c.push(cand(2560.0, 5.4, 84.0, 7.0));
        assert_eq!(best(&p, &c), 7);
        // Outside the box stays last, even in the band.
        let out = vec![cand(2800.0, 6.4, 91.0, 14.0), cand(2600.0, 5.8, 86.0, 18.0)];
        assert_eq!(best(&p, &out), 1);
    }
}
