//! The scenario file (TOML) and its validation. Raw TOML becomes a `Scenario` whose every
//! value is in range before anything starts; each refusal names the field and the reason.

use nodswarm_protocol::{ModelParams, PatchGeometry, PatchId};
use serde::{Deserialize, Serialize};

/// The default scenario (`world/core/scenarios/default.toml`, also shipped as
/// `deploy/scenarios/default.toml`), compiled in so that `run` works with no file at all.
pub const DEFAULT_SCENARIO_TOML: &str = include_str!("../scenarios/default.toml");

/// A scenario value that is out of range, or text that is not a scenario.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ScenarioError {
    #[error("{field}: {reason}")]
    Invalid { field: String, reason: String },
    #[error("scenario is not valid TOML: {0}")]
    Parse(String),
}

fn invalid(field: impl Into<String>, reason: impl Into<String>) -> ScenarioError {
    ScenarioError::Invalid {
        field: field.into(),
        reason: reason.into(),
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Scenario {
    pub name: String,
    pub seed: u64,
    pub duration_s: f64,
    pub dt_s: f64,
    /// Agents publish telemetry every n-th tick.
    #[serde(default = "one")]
    pub telemetry_every: u32,
    pub arena: Arena,
    pub patches: PatchGeometry,
    pub trash: Trash,
    pub model: ModelParams,
    pub robots: Robots,
    #[serde(default)]
    pub signals: Vec<Signal>,
    /// What the run's report shows.
    #[serde(default)]
    pub report: Report,
    /// Collision avoidance (off unless the scenario turns it on).
    #[serde(default)]
    pub safety: Safety,
}

/// The world's collision-avoidance filter (control barrier functions, see `safety.rs`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Safety {
    #[serde(default)]
    pub enabled: bool,
    /// Robots closer than this are in violation; the filter keeps them apart.
    #[serde(default = "Safety::default_radius")]
    pub safety_radius_m: f64,
    #[serde(default = "Safety::default_gain")]
    pub barrier_gain: f64,
    #[serde(default)]
    pub class_k: crate::safety::ClassK,
    /// Only robots within this range constrain each other (and count for the distance).
    #[serde(default = "Safety::default_sensing")]
    pub sensing_radius_m: f64,
}

impl Safety {
    fn default_radius() -> f64 {
        0.15
    }
    fn default_gain() -> f64 {
        100.0
    }
    fn default_sensing() -> f64 {
        0.5
    }
}

impl Default for Safety {
    fn default() -> Self {
        Self {
            enabled: false,
            safety_radius_m: Self::default_radius(),
            barrier_gain: Self::default_gain(),
            class_k: crate::safety::ClassK::default(),
            sensing_radius_m: Self::default_sensing(),
        }
    }
}

/// The report's choices: when to draw the arena and whose z, x, b to plot. Empty lists
/// mean "start, middle and end" and "the first three robots".
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Report {
    #[serde(default)]
    pub snapshot_times_s: Vec<f64>,
    #[serde(default)]
    pub robots: Vec<u32>,
}

fn one() -> u32 {
    1
}

/// The arena is the rectangle [-half_width_m, half_width_m] x [-half_height_m, half_height_m].
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Arena {
    pub half_width_m: f64,
    pub half_height_m: f64,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Trash {
    /// Pieces in patch 1 and patch 2 at t = 0.
    pub initial: [u32; 2],
    pub pickup_radius_m: f64,
    #[serde(default)]
    pub placement: TrashPlacement,
    #[serde(default)]
    pub events: Vec<TrashEvent>,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum TrashPlacement {
    /// Independent uniform positions in the patch, from the world's seeded stream.
    #[default]
    Uniform,
    /// A regular grid filling the patch (row-major), for reproducible hand-made layouts.
    Grid,
}

/// "At t = `t_s` add `count` pieces to patch `patch`" (placed like the initial pieces).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrashEvent {
    pub t_s: f64,
    pub patch: u8,
    pub count: u32,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Robots {
    pub count: u32,
    pub speed_max_mps: f64,
    #[serde(default)]
    pub placement: RobotPlacement,
    #[serde(default)]
    pub overrides: Vec<RobotOverride>,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum RobotPlacement {
    /// Even ids in patch 1, odd ids in patch 2, uniform in the patch.
    #[default]
    Alternate,
    /// Everyone uniform in patch 1.
    Patch1,
    /// Everyone uniform in patch 2.
    Patch2,
}

/// Per-robot differences from the shared values.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RobotOverride {
    pub id: u32,
    pub x_m: Option<f64>,
    pub y_m: Option<f64>,
    pub kx: Option<f64>,
    pub ky: Option<f64>,
    pub u: Option<f64>,
    pub speed_max_mps: Option<f64>,
}

/// An environment signal: "at t = `t_s` set u = `u` for robot `robot`".
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Signal {
    pub t_s: f64,
    pub robot: u32,
    pub u: f64,
}

/// The largest swarm a scenario may ask for; the bus was measured to 2000 sessions.
pub const MAX_ROBOTS: u32 = 10_000;

impl Scenario {
    pub fn from_toml(text: &str) -> Result<Self, ScenarioError> {
        let scenario: Scenario =
            toml::from_str(text).map_err(|e| ScenarioError::Parse(e.to_string()))?;
        scenario.validate()?;
        Ok(scenario)
    }

    pub fn default_scenario() -> Self {
        Self::from_toml(DEFAULT_SCENARIO_TOML).expect("the shipped default scenario is valid")
    }

    pub fn ticks(&self) -> u64 {
        (self.duration_s / self.dt_s).round() as u64
    }

    /// The first tick at or after simulated time `t_s`.
    pub fn tick_at(&self, t_s: f64) -> u64 {
        (t_s / self.dt_s - 1e-9).ceil().max(0.0) as u64
    }

    /// The model parameters of robot `id`, with its overrides applied.
    pub fn model_for(&self, id: u32) -> ModelParams {
        let mut m = self.model;
        if let Some(o) = self.override_for(id) {
            m.kx = o.kx.unwrap_or(m.kx);
            m.ky = o.ky.unwrap_or(m.ky);
            m.u = o.u.unwrap_or(m.u);
        }
        m
    }

    pub fn speed_max_for(&self, id: u32) -> f64 {
        self.override_for(id)
            .and_then(|o| o.speed_max_mps)
            .unwrap_or(self.robots.speed_max_mps)
    }

    pub fn override_for(&self, id: u32) -> Option<&RobotOverride> {
        self.robots.overrides.iter().find(|o| o.id == id)
    }

    /// Checks every value against its range. The first problem found is returned.
    pub fn validate(&self) -> Result<(), ScenarioError> {
        // Every positive quantity has an upper end too: beyond it a value is a typo, and it
        // would only overflow or stall the simulation. Names with their own, tighter range:
        let upper = |field: &str| -> f64 {
            match field {
                "arena.half_width_m"
                | "arena.half_height_m"
                | "patches.inner_x_m"
                | "patches.half_height_m" => 1_000.0,
                f if f.ends_with("speed_max_mps") => 100.0,
                "trash.pickup_radius_m" | "model.arrive_radius_m" | "safety.safety_radius_m" => {
                    10.0
                }
                "safety.sensing_radius_m" => 100.0,
                "model.q_min" | "model.z0_abs" => 100.0,
                f if f.starts_with("model.q0") || f.starts_with("model.eps") => 1e12,
                "model.stall_s" => 1e6,
                // Bounded by the tick count below.
                "duration_s" | "dt_s" => 1e9,
                "safety.barrier_gain" => 1e9,
                _ => 1e4,
            }
        };
        let positive = |field: &str, v: f64| -> Result<(), ScenarioError> {
            let hi = upper(field);
            if v.is_finite() && v > 0.0 && v <= hi {
                Ok(())
            } else {
                Err(invalid(
                    field,
                    format!("must be a finite number in (0, {hi}] (got {v})"),
                ))
            }
        };
        let non_negative = |field: &str, v: f64| -> Result<(), ScenarioError> {
            if v.is_finite() && v >= 0.0 {
                Ok(())
            } else {
                Err(invalid(
                    field,
                    format!("must be a finite number >= 0 (got {v})"),
                ))
            }
        };
        if self.name.is_empty() || self.name.len() > 64 {
            return Err(invalid("name", "must be 1 to 64 characters"));
        }
        positive("dt_s", self.dt_s)?;
        if self.dt_s > 1.0 {
            return Err(invalid(
                "dt_s",
                format!("must be at most 1 s (got {})", self.dt_s),
            ));
        }
        positive("duration_s", self.duration_s)?;
        if self.duration_s / self.dt_s > 1e8 {
            return Err(invalid("duration_s", "more than 10^8 ticks at this dt_s"));
        }
        if self.telemetry_every == 0 {
            return Err(invalid("telemetry_every", "must be at least 1"));
        }
        positive("arena.half_width_m", self.arena.half_width_m)?;
        positive("arena.half_height_m", self.arena.half_height_m)?;
        let g = &self.patches;
        positive("patches.inner_x_m", g.inner_x_m)?;
        positive("patches.half_height_m", g.half_height_m)?;
        if !(g.outer_x_m.is_finite() && g.outer_x_m > g.inner_x_m) {
            return Err(invalid(
                "patches.outer_x_m",
                format!(
                    "must be greater than patches.inner_x_m = {} (got {})",
                    g.inner_x_m, g.outer_x_m
                ),
            ));
        }
        if g.outer_x_m > self.arena.half_width_m || g.half_height_m > self.arena.half_height_m {
            return Err(invalid("patches", "the patches must lie inside the arena"));
        }
        positive("trash.pickup_radius_m", self.trash.pickup_radius_m)?;
        for (i, n) in self.trash.initial.iter().enumerate() {
            if *n > 1_000_000 {
                return Err(invalid(
                    format!("trash.initial[{i}]"),
                    "at most 1000000 pieces per patch",
                ));
            }
        }
        for (i, e) in self.trash.events.iter().enumerate() {
            non_negative(&format!("trash.events[{i}].t_s"), e.t_s)?;
            if PatchId::from_number(e.patch).is_none() {
                return Err(invalid(
                    format!("trash.events[{i}].patch"),
                    format!("must be 1 or 2 (got {})", e.patch),
                ));
            }
            if e.count == 0 || e.count > 1_000_000 {
                return Err(invalid(
                    format!("trash.events[{i}].count"),
                    "must be 1 to 1000000",
                ));
            }
        }
        let m = &self.model;
        positive("model.d", m.d)?;
        positive("model.u", m.u)?;
        positive("model.k", m.k)?;
        positive("model.sigma", m.sigma)?;
        positive("model.kx", m.kx)?;
        positive("model.ky", m.ky)?;
        positive("model.kz", m.kz)?;
        positive("model.q0", m.q0)?;
        positive("model.eps", m.eps)?;
        if m.eps >= m.q0 {
            return Err(invalid(
                "model.eps",
                format!(
                    "must be much smaller than model.q0 = {} (got {})",
                    m.q0, m.eps
                ),
            ));
        }
        positive("model.q_min", m.q_min)?;
        positive("model.z0_abs", m.z0_abs)?;
        positive("model.arrive_radius_m", m.arrive_radius_m)?;
        positive("model.stall_s", m.stall_s)?;
        if m.substeps == 0 || m.substeps > 1000 {
            return Err(invalid("model.substeps", "must be 1 to 1000"));
        }
        let r = &self.robots;
        if r.count == 0 || r.count > MAX_ROBOTS {
            return Err(invalid(
                "robots.count",
                format!("must be 1 to {MAX_ROBOTS} (got {})", r.count),
            ));
        }
        positive("robots.speed_max_mps", r.speed_max_mps)?;
        for (i, o) in r.overrides.iter().enumerate() {
            let f = |name: &str| format!("robots.overrides[{i}].{name}");
            if o.id >= r.count {
                return Err(invalid(
                    f("id"),
                    format!("no robot {} among {} robots", o.id, r.count),
                ));
            }
            if r.overrides[..i].iter().any(|p| p.id == o.id) {
                return Err(invalid(f("id"), format!("robot {} listed twice", o.id)));
            }
            if let Some(x) = o.x_m {
                if !(x.is_finite() && x.abs() <= self.arena.half_width_m) {
                    return Err(invalid(f("x_m"), format!("{x} is outside the arena")));
                }
            }
            if let Some(y) = o.y_m {
                if !(y.is_finite() && y.abs() <= self.arena.half_height_m) {
                    return Err(invalid(f("y_m"), format!("{y} is outside the arena")));
                }
            }
            for (name, v) in [("kx", o.kx), ("ky", o.ky), ("u", o.u)] {
                if let Some(v) = v {
                    positive(&f(name), v)?;
                }
            }
            if let Some(v) = o.speed_max_mps {
                non_negative(&f("speed_max_mps"), v)?;
                if v > 100.0 {
                    return Err(invalid(
                        f("speed_max_mps"),
                        format!("must be at most 100 (got {v})"),
                    ));
                }
            }
        }
        positive("safety.safety_radius_m", self.safety.safety_radius_m)?;
        positive("safety.barrier_gain", self.safety.barrier_gain)?;
        positive("safety.sensing_radius_m", self.safety.sensing_radius_m)?;
        if self.safety.sensing_radius_m < self.safety.safety_radius_m {
            return Err(invalid(
                "safety.sensing_radius_m",
                "must be at least safety.safety_radius_m",
            ));
        }
        for (i, t) in self.report.snapshot_times_s.iter().enumerate() {
            // Times after the end (a shortened run) are skipped by the report.
            non_negative(&format!("report.snapshot_times_s[{i}]"), *t)?;
        }
        for (i, id) in self.report.robots.iter().enumerate() {
            if *id >= r.count {
                return Err(invalid(
                    format!("report.robots[{i}]"),
                    format!("no robot {id} among {} robots", r.count),
                ));
            }
        }
        for (i, s) in self.signals.iter().enumerate() {
            non_negative(&format!("signals[{i}].t_s"), s.t_s)?;
            positive(&format!("signals[{i}].u"), s.u)?;
            if s.robot >= r.count {
                return Err(invalid(
                    format!("signals[{i}].robot"),
                    format!("no robot {} among {} robots", s.robot, r.count),
                ));
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn with(edit: impl FnOnce(&mut toml::Table)) -> Result<Scenario, ScenarioError> {
        let mut table: toml::Table = toml::from_str(DEFAULT_SCENARIO_TOML).expect("toml");
        edit(&mut table);
        Scenario::from_toml(&toml::to_string(&table).expect("serializes"))
    }

    fn section<'a>(t: &'a mut toml::Table, name: &str) -> &'a mut toml::Table {
        t.get_mut(name)
            .and_then(|v| v.as_table_mut())
            .expect("section exists")
    }

    fn field_of(r: Result<Scenario, ScenarioError>) -> String {
        match r {
            Err(ScenarioError::Invalid { field, .. }) => field,
            other => panic!("expected an invalid field, got {other:?}"),
        }
    }

    #[test]
    fn the_default_scenario_is_valid() {
        let s = Scenario::default_scenario();
        assert_eq!(s.ticks(), 2400);
    }

    #[test]
    fn values_beyond_their_upper_end_are_refused_with_their_field() {
        assert_eq!(
            field_of(with(|t| {
                section(t, "model").insert("k".into(), 1e9.into());
            })),
            "model.k"
        );
        assert_eq!(
            field_of(with(|t| {
                section(t, "robots").insert("speed_max_mps".into(), 3e8.into());
            })),
            "robots.speed_max_mps"
        );
        assert_eq!(
            field_of(with(|t| {
                section(t, "arena").insert("half_width_m".into(), 1e7.into());
            })),
            "arena.half_width_m"
        );
    }

    #[test]
    fn out_of_range_values_are_refused_with_their_field() {
        assert_eq!(
            field_of(with(|t| {
                section(t, "model").insert("sigma".into(), (-0.1).into());
            })),
            "model.sigma"
        );
        assert_eq!(
            field_of(with(|t| {
                t.insert("dt_s".into(), 0.0.into());
            })),
            "dt_s"
        );
        assert_eq!(
            field_of(with(|t| {
                section(t, "robots").insert("count".into(), 0.into());
            })),
            "robots.count"
        );
        assert_eq!(
            field_of(with(|t| {
                section(t, "patches").insert("outer_x_m".into(), 0.2.into());
            })),
            "patches.outer_x_m"
        );
    }

    #[test]
    fn unknown_fields_and_wrong_types_are_parse_errors_naming_them() {
        let err = with(|t| {
            section(t, "model").insert("sigmaa".into(), 0.1.into());
        })
        .expect_err("typo accepted");
        assert!(err.to_string().contains("sigmaa"), "{err}");
        let err = with(|t| {
            section(t, "model").insert("d".into(), "one".into());
        })
        .expect_err("string accepted");
        assert!(err.to_string().contains("d"), "{err}");
    }

    #[test]
    fn event_times_map_to_the_first_tick_at_or_after_them() {
        let s = Scenario::default_scenario();
        assert_eq!(s.tick_at(0.0), 0);
        assert_eq!(s.tick_at(20.0), 400);
        assert_eq!(s.tick_at(20.01), 401);
    }
}
