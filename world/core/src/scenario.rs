//! The scenario file (TOML) and its validation. Raw TOML becomes a `Scenario` whose every
//! value is in range before anything starts; each refusal names the field and the reason.
//! It reads no file: the caller hands in the text (the default one is compiled in).

use nodswarm_protocol::{ModelParams, PatchGeometry, PatchId, Policy};

pub use crate::links::{Links, Loss};
use serde::{Deserialize, Serialize};

/// The default scenario (`world/core/scenarios/default.toml`, also shipped as
/// `deploy/scenarios/default.toml`), compiled in so that `run` works with no file at all.
pub const DEFAULT_SCENARIO_TOML: &str = include_str!("../scenarios/default.toml");

/// A scenario value that is out of range, or text that is not a scenario.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ScenarioError {
    #[error("{field}: {reason}")]
    Invalid { field: String, reason: String },
    /// A value the file's TOML holds but the scenario cannot take (an unknown field or
    /// choice, a missing field, a value of the wrong type or sign), with the line of the
    /// text it is on when the text has one.
    #[error("{field}: {reason}{}", line.map(|l| format!(" (line {l})")).unwrap_or_default())]
    Refused {
        field: String,
        reason: String,
        line: Option<usize>,
    },
    #[error("not valid TOML: {0}")]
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
    /// Loss and delay on the links between the world and the agents (none unless set).
    #[serde(default)]
    pub links: Links,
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
    /// Pieces in patch 1 and patch 2 at t = 0: exactly two counts.
    #[serde(deserialize_with = "two_counts")]
    pub initial: [u32; 2],
    pub pickup_radius_m: f64,
    #[serde(default)]
    pub placement: TrashPlacement,
    #[serde(default)]
    pub events: Vec<TrashEvent>,
}

/// `trash.initial` as written: one count per patch, two in all. (A fixed-size array
/// would take the first two of a longer list and drop the rest without a word.)
/// A binary format (a checkpoint's bincode) writes the array as it is, without a length,
/// and is read back the same way.
fn two_counts<'de, D: serde::Deserializer<'de>>(d: D) -> Result<[u32; 2], D::Error> {
    if !d.is_human_readable() {
        return <[u32; 2]>::deserialize(d);
    }
    let counts = Vec::<u32>::deserialize(d)?;
    <[u32; 2]>::try_from(counts.as_slice()).map_err(|_| {
        serde::de::Error::custom(format!(
            "trash.initial: expected 2 counts, one per patch (got {})",
            counts.len()
        ))
    })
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
    /// This robot's decision rule, in place of `model.policy`.
    pub policy: Option<Policy>,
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
        // The syntax first: text that is not TOML is refused with its line and column.
        let table: toml::Table =
            toml::from_str(text).map_err(|e| ScenarioError::Parse(e.to_string()))?;
        // Then the fields. Only a deserialization from the table says which field a
        // refusal is about, and only one from the text says on which line.
        let scenario = Scenario::deserialize(toml::Value::Table(table)).map_err(|e| {
            let line = toml::from_str::<Scenario>(text)
                .err()
                .and_then(|e| e.span())
                .map(|span| text[..span.start.min(text.len())].matches('\n').count() + 1);
            refused(&e, line)
        })?;
        scenario.validate()?;
        Ok(scenario)
    }

    /// This scenario shortened (or lengthened) to `duration_s` from outside the file
    /// (`--duration`, `--ticks`): the trash events, signals and snapshot times after the
    /// new end are dropped, since the shorter run never reaches them. Not validated.
    pub fn with_duration(mut self, duration_s: f64) -> Self {
        self.duration_s = duration_s;
        self.drop_after_end();
        self
    }

    /// Drops the trash events, signals and snapshot times that lie after the end.
    pub fn drop_after_end(&mut self) {
        let end = self.duration_s;
        self.trash.events.retain(|e| e.t_s <= end);
        self.signals.retain(|s| s.t_s <= end);
        self.report.snapshot_times_s.retain(|t| *t <= end);
    }

    pub fn default_scenario() -> Self {
        Self::from_toml(DEFAULT_SCENARIO_TOML).expect("the shipped default scenario is valid")
    }

    /// Every piece the run places: both patches' initial ones and every event's.
    pub fn pieces_total(&self) -> u64 {
        let t = &self.trash;
        t.initial.iter().map(|n| u64::from(*n)).sum::<u64>()
            + t.events.iter().map(|e| u64::from(e.count)).sum::<u64>()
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
            m.policy = o.policy.unwrap_or(m.policy);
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

    /// This scenario with `n` robots at the scenario's own density (`--keep-density`, the
    /// rule of docs/scenarios.md). With N0 = `robots.count` and c = sqrt(n / N0), every
    /// length of the layout grows by c: the arena's half sizes, the patches' `inner_x_m`,
    /// `outer_x_m` (so l too) and `half_height_m`, and the start positions that overrides
    /// give; so the arena's and each patch's area grow by c^2 = n / N0 and robots per m^2
    /// stay as they were. The numbers of pieces (initial and added) grow by n / N0,
    /// rounded, so pieces per robot and per m^2 stay too. What belongs to a robot stays:
    /// speed limits, pickup, arrival, safety and sensing radii, gains, times and the model.
    /// At n = N0 the scenario is returned unchanged. The result is validated.
    pub fn at_density(&self, n: u32) -> Result<Self, ScenarioError> {
        let n0 = self.robots.count;
        if n0 == 0 {
            return Err(invalid(
                "robots.count",
                "must be at least 1 to keep its density",
            ));
        }
        let mut t = self.clone();
        t.robots.count = n;
        if n != n0 {
            let area = f64::from(n) / f64::from(n0);
            let c = area.sqrt();
            let name = format!("{}-n{n}", self.name);
            if name.len() <= 64 {
                t.name = name;
            }
            t.arena.half_width_m *= c;
            t.arena.half_height_m *= c;
            t.patches.inner_x_m *= c;
            t.patches.outer_x_m *= c;
            t.patches.half_height_m *= c;
            for o in &mut t.robots.overrides {
                o.x_m = o.x_m.map(|x| x * c);
                o.y_m = o.y_m.map(|y| y * c);
            }
            // Counts above the validated bound are refused by `validate` below.
            let more = |k: u32| (f64::from(k) * area).round().min(f64::from(u32::MAX)) as u32;
            t.trash.initial = self.trash.initial.map(more);
            for e in &mut t.trash.events {
                e.count = more(e.count);
            }
        }
        t.validate()?;
        Ok(t)
    }

    /// Checks every value against its range. The first problem found is returned.
    pub fn validate(&self) -> Result<(), ScenarioError> {
        check_name(&self.name)?;
        check("dt_s", self.dt_s, Bound::DT_S)?;
        check("duration_s", self.duration_s, Bound::TIME_S)?;
        if self.duration_s / self.dt_s > 1e8 {
            return Err(invalid("duration_s", "more than 10^8 ticks at this dt_s"));
        }
        if self.duration_s < self.dt_s {
            return Err(invalid(
                "duration_s",
                format!(
                    "must be at least one tick, dt_s = {} s (got {})",
                    self.dt_s, self.duration_s
                ),
            ));
        }
        if self.telemetry_every == 0 {
            return Err(invalid("telemetry_every", "must be at least 1"));
        }
        self.validate_geometry()?;
        self.validate_trash()?;
        self.validate_model()?;
        self.validate_robots()?;
        self.validate_safety()?;
        self.validate_links()?;
        self.validate_report_and_signals()
    }

    fn validate_geometry(&self) -> Result<(), ScenarioError> {
        check("arena.half_width_m", self.arena.half_width_m, Bound::SIZE_M)?;
        check(
            "arena.half_height_m",
            self.arena.half_height_m,
            Bound::SIZE_M,
        )?;
        let g = &self.patches;
        check("patches.inner_x_m", g.inner_x_m, Bound::SIZE_M)?;
        check("patches.half_height_m", g.half_height_m, Bound::SIZE_M)?;
        if !(g.outer_x_m.is_finite() && g.outer_x_m > g.inner_x_m) {
            return Err(invalid(
                "patches.outer_x_m",
                format!(
                    "must be greater than patches.inner_x_m = {} (got {})",
                    shown(g.inner_x_m),
                    shown(g.outer_x_m)
                ),
            ));
        }
        if g.outer_x_m > self.arena.half_width_m || g.half_height_m > self.arena.half_height_m {
            return Err(invalid("patches", "the patches must lie inside the arena"));
        }
        Ok(())
    }

    fn validate_trash(&self) -> Result<(), ScenarioError> {
        let t = &self.trash;
        check("trash.pickup_radius_m", t.pickup_radius_m, Bound::RADIUS_M)?;
        for (i, n) in t.initial.iter().enumerate() {
            if *n > MAX_PIECES {
                return Err(invalid(
                    format!("trash.initial[{i}]"),
                    format!("at most {MAX_PIECES} pieces per patch (got {n})"),
                ));
            }
        }
        at_most("trash.events", t.events.len(), MAX_TRASH_EVENTS, "events")?;
        for (i, e) in t.events.iter().enumerate() {
            check(&format!("trash.events[{i}].t_s"), e.t_s, Bound::NonNegative)?;
            self.check_within_run(&format!("trash.events[{i}].t_s"), e.t_s)?;
            if PatchId::from_number(e.patch).is_none() {
                return Err(invalid(
                    format!("trash.events[{i}].patch"),
                    format!("must be 1 or 2 (got {})", e.patch),
                ));
            }
            if e.count == 0 || e.count > MAX_PIECES {
                return Err(invalid(
                    format!("trash.events[{i}].count"),
                    format!("must be 1 to {MAX_PIECES} (got {})", e.count),
                ));
            }
        }
        let total = self.pieces_total();
        if total > MAX_PIECES_TOTAL {
            return Err(invalid(
                "trash",
                format!(
                    "at most {MAX_PIECES_TOTAL} pieces in all, initial and every event's \
                     (got {total})"
                ),
            ));
        }
        Ok(())
    }

    fn validate_model(&self) -> Result<(), ScenarioError> {
        let m = &self.model;
        check("model.d", m.d, Bound::COEFFICIENT)?;
        check("model.u", m.u, Bound::COEFFICIENT)?;
        check("model.k", m.k, Bound::COEFFICIENT)?;
        check("model.sigma", m.sigma, Bound::COEFFICIENT)?;
        check("model.kx", m.kx, Bound::COEFFICIENT)?;
        check("model.ky", m.ky, Bound::COEFFICIENT)?;
        check("model.kz", m.kz, Bound::COEFFICIENT)?;
        check("model.q0", m.q0, Bound::EFFICIENCY)?;
        check("model.eps", m.eps, Bound::EFFICIENCY)?;
        if m.eps >= m.q0 {
            return Err(invalid(
                "model.eps",
                format!(
                    "must be much smaller than model.q0 = {} (got {})",
                    shown(m.q0),
                    shown(m.eps)
                ),
            ));
        }
        check("model.q_min", m.q_min, Bound::MODEL_LEVEL)?;
        check("model.z0_abs", m.z0_abs, Bound::MODEL_LEVEL)?;
        check("model.arrive_radius_m", m.arrive_radius_m, Bound::RADIUS_M)?;
        check("model.stall_s", m.stall_s, Bound::STALL_S)?;
        if m.substeps == 0 || m.substeps > 1000 {
            return Err(invalid("model.substeps", "must be 1 to 1000"));
        }
        // An agent integrates z by RK4 sub-steps of h = dt_s / substeps. Far from 0, where
        // eta vanishes and tanh is flat, dz/dt = -d z plus terms bounded by the other
        // parameters, so each sub-step multiplies z by R(-h d), R(w) = 1 + w + w^2/2 +
        // w^3/6 + w^4/24, plus a bounded amount: z stays bounded exactly when |R(-h d)|
        // <= 1, that is h d <= 2.785 (RK4's stability interval on the real axis); beyond,
        // z grows geometrically to infinity within a few hundred ticks. The other terms
        // cannot do that (test `the_largest_d_the_scenario_allows_is_survived_...`).
        let h_s = self.dt_s / f64::from(m.substeps);
        if m.d * h_s > MAX_D_STEP {
            let need = (m.d * self.dt_s / MAX_D_STEP).ceil();
            return Err(invalid(
                "model.d",
                format!(
                    "d * dt_s / substeps must be at most {MAX_D_STEP}, where the agents' RK4 \
                     sub-steps of the opinion stay stable (got {} * {} / {} = {}; raise \
                     model.substeps to at least {need} or lower dt_s)",
                    m.d,
                    self.dt_s,
                    m.substeps,
                    m.d * h_s
                ),
            ));
        }
        if m.sigma < MIN_SIGMA {
            // 2 sigma^2 must stay a normal number: eta(0) = exp(-0 / 0) would be NaN.
            return Err(invalid(
                "model.sigma",
                format!("must be at least {MIN_SIGMA} (got {})", m.sigma),
            ));
        }
        check("model.response_theta", m.response_theta, Bound::COEFFICIENT)?;
        check(
            "model.response_rate_per_s",
            m.response_rate_per_s,
            Bound::RATE_PER_S,
        )?;
        check(
            "model.random_rate_per_s",
            m.random_rate_per_s,
            Bound::RATE_PER_S,
        )?;
        Ok(())
    }

    fn validate_robots(&self) -> Result<(), ScenarioError> {
        let r = &self.robots;
        if r.count == 0 || r.count > MAX_ROBOTS {
            return Err(invalid(
                "robots.count",
                format!("must be 1 to {MAX_ROBOTS} (got {})", r.count),
            ));
        }
        check("robots.speed_max_mps", r.speed_max_mps, Bound::SPEED_MPS)?;
        // Each robot at most once, so the list is at most as long as the swarm.
        at_most(
            "robots.overrides",
            r.overrides.len(),
            r.count as usize,
            "overrides, one per robot",
        )?;
        let mut seen = std::collections::BTreeSet::new();
        for (i, o) in r.overrides.iter().enumerate() {
            let f = |name: &str| format!("robots.overrides[{i}].{name}");
            if o.id >= r.count {
                return Err(invalid(
                    f("id"),
                    format!("no robot {} among {} robots", o.id, r.count),
                ));
            }
            if !seen.insert(o.id) {
                return Err(invalid(f("id"), format!("robot {} listed twice", o.id)));
            }
            if let Some(x) = o.x_m {
                if !(x.is_finite() && x.abs() <= self.arena.half_width_m) {
                    return Err(invalid(
                        f("x_m"),
                        format!("{} is outside the arena", shown(x)),
                    ));
                }
            }
            if let Some(y) = o.y_m {
                if !(y.is_finite() && y.abs() <= self.arena.half_height_m) {
                    return Err(invalid(
                        f("y_m"),
                        format!("{} is outside the arena", shown(y)),
                    ));
                }
            }
            for (name, v) in [("kx", o.kx), ("ky", o.ky), ("u", o.u)] {
                if let Some(v) = v {
                    check(&f(name), v, Bound::COEFFICIENT)?;
                }
            }
            if let Some(v) = o.speed_max_mps {
                // Zero is allowed here: a robot that never moves.
                check(&f("speed_max_mps"), v, Bound::OVERRIDE_SPEED_MPS)?;
            }
        }
        Ok(())
    }

    fn validate_safety(&self) -> Result<(), ScenarioError> {
        let s = &self.safety;
        check("safety.safety_radius_m", s.safety_radius_m, Bound::RADIUS_M)?;
        check("safety.barrier_gain", s.barrier_gain, Bound::GAIN)?;
        check(
            "safety.sensing_radius_m",
            s.sensing_radius_m,
            Bound::SENSING_M,
        )?;
        if s.sensing_radius_m < s.safety_radius_m {
            return Err(invalid(
                "safety.sensing_radius_m",
                "must be at least safety.safety_radius_m",
            ));
        }
        Ok(())
    }

    fn validate_links(&self) -> Result<(), ScenarioError> {
        let l = &self.links;
        for (direction, loss) in [("observations", l.observations), ("commands", l.commands)] {
            for (name, p) in loss.probabilities() {
                if !(0.0..=1.0).contains(&p) {
                    return Err(invalid(
                        format!("links.{direction}.{name}"),
                        format!("must be a probability in [0, 1] (got {})", shown(p)),
                    ));
                }
            }
        }
        if l.delay_ticks > Links::MAX_DELAY_TICKS {
            return Err(invalid(
                "links.delay_ticks",
                format!(
                    "must be at most {} (got {})",
                    Links::MAX_DELAY_TICKS,
                    l.delay_ticks
                ),
            ));
        }
        Ok(())
    }

    fn validate_report_and_signals(&self) -> Result<(), ScenarioError> {
        let count = self.robots.count;
        let r = &self.report;
        at_most(
            "report.snapshot_times_s",
            r.snapshot_times_s.len(),
            MAX_REPORT_LIST,
            "times",
        )?;
        at_most("report.robots", r.robots.len(), MAX_REPORT_LIST, "robots")?;
        at_most("signals", self.signals.len(), MAX_SIGNALS, "signals")?;
        for (i, t) in self.report.snapshot_times_s.iter().enumerate() {
            let field = format!("report.snapshot_times_s[{i}]");
            check(&field, *t, Bound::NonNegative)?;
            self.check_within_run(&field, *t)?;
        }
        for (i, id) in self.report.robots.iter().enumerate() {
            if *id >= count {
                return Err(invalid(
                    format!("report.robots[{i}]"),
                    format!("no robot {id} among {count} robots"),
                ));
            }
            if r.robots[..i].contains(id) {
                return Err(invalid(
                    format!("report.robots[{i}]"),
                    format!("robot {id} listed twice"),
                ));
            }
        }
        for (i, s) in self.signals.iter().enumerate() {
            check(&format!("signals[{i}].t_s"), s.t_s, Bound::NonNegative)?;
            self.check_within_run(&format!("signals[{i}].t_s"), s.t_s)?;
            check(&format!("signals[{i}].u"), s.u, Bound::COEFFICIENT)?;
            if s.robot >= count {
                return Err(invalid(
                    format!("signals[{i}].robot"),
                    format!("no robot {} among {count} robots", s.robot),
                ));
            }
        }
        Ok(())
    }
}

/// The largest d * dt_s / substeps: just inside 2.785, where RK4's amplification of
/// dz/dt = -d z over one sub-step, R(-h d), reaches 1.
pub const MAX_D_STEP: f64 = 2.78;
/// The narrowest switch eta: below, 2 sigma^2 is no longer a normal number.
pub const MIN_SIGMA: f64 = 1e-6;

impl Scenario {
    /// A time at which something happens in the run: not after its end, where it would
    /// never happen.
    fn check_within_run(&self, field: &str, t_s: f64) -> Result<(), ScenarioError> {
        if t_s > self.duration_s {
            return Err(invalid(
                field,
                format!(
                    "must be within the run, at most duration_s = {} s (got {})",
                    shown(self.duration_s),
                    shown(t_s)
                ),
            ));
        }
        Ok(())
    }
}

/// Serde's refusal of a field as `field: reason`. A deserialization from a TOML value
/// ends its text with the path of the value it was at (`in \`model.policy\``).
fn refused(e: &toml::de::Error, line: Option<usize>) -> ScenarioError {
    let message = e.message().trim();
    let shown = e.to_string();
    let path = shown
        .lines()
        .find_map(|l| l.trim().strip_prefix("in `")?.strip_suffix('`'))
        .unwrap_or("");
    let within = |name: &str| {
        if path.is_empty() {
            name.to_owned()
        } else {
            format!("{path}.{name}")
        }
    };
    let quoted = |prefix: &str| -> Option<(String, String)> {
        let rest = message.strip_prefix(prefix)?;
        let (name, rest) = rest.split_once('`')?;
        Some((name.to_owned(), rest.trim_start_matches(", ").to_owned()))
    };
    let section = if path.is_empty() {
        "the scenario".to_owned()
    } else {
        format!("[{path}]")
    };
    let (field, reason) = if let Some((name, expected)) = quoted("unknown field `") {
        (
            within(&name),
            format!("{name} is not a field of {section} ({expected})"),
        )
    } else if let Some((name, _)) = quoted("missing field `") {
        (within(&name), format!("missing; {section} needs it"))
    } else {
        let field = if path.is_empty() { "scenario" } else { path };
        (field.to_owned(), plain_types(message))
    };
    ScenarioError::Refused {
        field,
        reason,
        line,
    }
}

/// Serde's names of Rust's integer types in words.
fn plain_types(message: &str) -> String {
    let mut m = message.to_owned();
    for (ty, words) in [
        ("u8", "a whole number from 0 to 255"),
        ("u32", "a whole number from 0 to 4294967295"),
        ("u64", "a whole number from 0 to 18446744073709551615"),
        ("f64", "a number"),
        ("a boolean", "true or false"),
    ] {
        m = m.replace(&format!("expected {ty}"), &format!("expected {words}"));
    }
    m
}

/// A number as a message shows it: in full when that is short, else in scientific
/// notation (1e308 is not written with 309 digits).
pub fn shown(v: f64) -> String {
    let a = v.abs();
    if v.is_finite() && v != 0.0 && !(1e-6..1e15).contains(&a) {
        format!("{v:e}")
    } else {
        format!("{v}")
    }
}

/// The most pieces a patch may start with, or an event may add.
pub const MAX_PIECES: u32 = 1_000_000;
/// The most pieces a run may place in all, initial and added: every piece is an event of
/// the log, a row of `trash.csv` and a dot on the report's arena.
pub const MAX_PIECES_TOTAL: u64 = 1_000_000;
/// The most `[[trash.events]]`.
pub const MAX_TRASH_EVENTS: usize = 1_000;
/// The most `[[signals]]`.
pub const MAX_SIGNALS: usize = 10_000;
/// The most entries of `report.snapshot_times_s` (one arena plot each) and of
/// `report.robots` (one line in each opinion panel).
pub const MAX_REPORT_LIST: usize = 20;

/// A list `field` of `len` entries, at most `max` of `what`.
fn at_most(field: &str, len: usize, max: usize, what: &str) -> Result<(), ScenarioError> {
    if len > max {
        return Err(invalid(field, format!("at most {max} {what} (got {len})")));
    }
    Ok(())
}

/// A name safe as a file name and on a command line: 1 to 64 ASCII letters, digits, `-`,
/// `_` and `.`, starting with a letter or a digit (never a flag, never `..`, no `/`).
fn check_name(name: &str) -> Result<(), ScenarioError> {
    let safe = |c: char| c.is_ascii_alphanumeric() || matches!(c, '-' | '_' | '.');
    let first_ok = name.starts_with(|c: char| c.is_ascii_alphanumeric());
    if name.is_empty() || name.len() > 64 || !first_ok || !name.chars().all(safe) {
        return Err(invalid(
            "name",
            format!(
                "must be 1 to 64 ASCII letters, digits, '-', '_' or '.', starting with a \
                 letter or a digit (got {name:?})"
            ),
        ));
    }
    Ok(())
}

/// The range a number of the scenario must lie in. Every positive quantity has an upper
/// end too: beyond it a value is a typo, and it would only overflow or stall the
/// simulation.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Bound {
    /// Finite, in (0, max].
    Positive { max: f64 },
    /// Finite and >= 0.
    NonNegative,
    /// Finite, in [0, max].
    NonNegativeAtMost { max: f64 },
}

impl Bound {
    /// Gains, rates and other model coefficients.
    const COEFFICIENT: Self = Self::Positive { max: 1e4 };
    /// The arena's and the patches' sizes.
    const SIZE_M: Self = Self::Positive { max: 1_000.0 };
    const SPEED_MPS: Self = Self::Positive { max: 100.0 };
    /// Pickup, arrival and safety radii.
    const RADIUS_M: Self = Self::Positive { max: 10.0 };
    const SENSING_M: Self = Self::Positive { max: 100.0 };
    /// The model's q_min and |z(0)|.
    const MODEL_LEVEL: Self = Self::Positive { max: 100.0 };
    /// The efficiency offsets q0 and eps.
    const EFFICIENCY: Self = Self::Positive { max: 1e12 };
    const STALL_S: Self = Self::Positive { max: 1e6 };
    /// The duration; the tick count bounds it further.
    const TIME_S: Self = Self::Positive { max: 1e9 };
    /// The step: a control rate of at least 1 Hz.
    const DT_S: Self = Self::Positive { max: 1.0 };
    const GAIN: Self = Self::Positive { max: 1e9 };
    /// A robot's own speed limit may be 0 (it stands still).
    const OVERRIDE_SPEED_MPS: Self = Self::NonNegativeAtMost { max: 100.0 };
    /// A baseline policy's switching rate; 0 never switches.
    const RATE_PER_S: Self = Self::NonNegativeAtMost { max: 1e3 };
}

/// `value` of `field` within `bound`, or the error that names the field and the range.
fn check(field: &str, value: f64, bound: Bound) -> Result<(), ScenarioError> {
    let v = value;
    match bound {
        Bound::Positive { max } if !(v.is_finite() && v > 0.0 && v <= max) => Err(invalid(
            field,
            format!(
                "must be a finite number in (0, {}] (got {})",
                shown(max),
                shown(v)
            ),
        )),
        Bound::NonNegative | Bound::NonNegativeAtMost { .. } if !(v.is_finite() && v >= 0.0) => {
            Err(invalid(
                field,
                format!("must be a finite number >= 0 (got {})", shown(v)),
            ))
        }
        Bound::NonNegativeAtMost { max } if v > max => Err(invalid(
            field,
            format!("must be at most {} (got {})", shown(max), shown(v)),
        )),
        _ => Ok(()),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Robots per m^2 of the arena and of the two patches together.
    fn densities(s: &Scenario) -> (f64, f64) {
        let n = f64::from(s.robots.count);
        let arena = 4.0 * s.arena.half_width_m * s.arena.half_height_m;
        let g = &s.patches;
        let patches = 2.0 * (g.outer_x_m - g.inner_x_m) * 2.0 * g.half_height_m;
        (n / arena, n / patches)
    }

    #[test]
    fn a_scenario_at_its_density_keeps_robots_and_pieces_per_square_metre() {
        let base = Scenario::default_scenario();
        assert_eq!(base.at_density(base.robots.count), Ok(base.clone()));
        let (arena0, patches0) = densities(&base);
        let pieces = |s: &Scenario| {
            f64::from(s.trash.initial[0] + s.trash.initial[1])
                + s.trash
                    .events
                    .iter()
                    .map(|e| f64::from(e.count))
                    .sum::<f64>()
        };
        for n in [1, 13, 100, 1000, 5000, MAX_ROBOTS] {
            let s = base.at_density(n).expect("valid at any allowed size");
            assert_eq!(s.robots.count, n);
            // The rule scales lengths by sqrt(n / N0), so areas by n / N0: densities are
            // equal up to the rounding of a square root and two products (a few ulps).
            let (arena, patches) = densities(&s);
            assert!(
                (arena / arena0 - 1.0).abs() < 1e-12,
                "{n}: {arena} vs {arena0}"
            );
            assert!((patches / patches0 - 1.0).abs() < 1e-12, "{n}");
            // Pieces per robot: each count is rounded, by at most half a piece.
            let per_robot = pieces(&s) / f64::from(n);
            let per_robot0 = pieces(&base) / f64::from(base.robots.count);
            let counts = 2.0 + s.trash.events.len() as f64;
            assert!((per_robot - per_robot0).abs() <= 0.5 * counts / f64::from(n));
            // What belongs to a robot stays.
            assert_eq!(s.robots.speed_max_mps, base.robots.speed_max_mps);
            assert_eq!(s.trash.pickup_radius_m, base.trash.pickup_radius_m);
            assert_eq!(s.safety, base.safety);
            assert_eq!(s.model, base.model);
        }
        let too_many = base.at_density(MAX_ROBOTS + 1).expect_err("over the bound");
        assert_eq!(field_of(Err(too_many)), "robots.count");
    }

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

    /// The default scenario with `path` ("dt_s" or "section.key") set to `value`.
    fn with_value(path: &str, value: impl Into<toml::Value>) -> Result<Scenario, ScenarioError> {
        with(|t| match path.split_once('.') {
            Some((name, key)) => {
                section(t, name).insert(key.into(), value.into());
            }
            None => {
                t.insert(path.into(), value.into());
            }
        })
    }

    fn field_of(r: Result<Scenario, ScenarioError>) -> String {
        match r {
            Err(ScenarioError::Invalid { field, .. }) => field,
            other => panic!("expected an invalid field, got {other:?}"),
        }
    }

    fn message_of(r: Result<Scenario, ScenarioError>) -> String {
        r.expect_err("accepted").to_string()
    }

    #[test]
    fn the_default_scenario_is_valid() {
        let s = Scenario::default_scenario();
        assert_eq!(s.ticks(), 2400);
    }

    #[test]
    fn values_beyond_their_upper_end_are_refused_with_their_field() {
        assert_eq!(field_of(with_value("model.k", 1e9)), "model.k");
        assert_eq!(
            field_of(with_value("robots.speed_max_mps", 3e8)),
            "robots.speed_max_mps"
        );
        assert_eq!(
            field_of(with_value("arena.half_width_m", 1e7)),
            "arena.half_width_m"
        );
    }

    #[test]
    fn out_of_range_values_are_refused_with_their_field() {
        assert_eq!(field_of(with_value("model.sigma", -0.1)), "model.sigma");
        assert_eq!(field_of(with_value("dt_s", 0.0)), "dt_s");
        assert_eq!(field_of(with_value("robots.count", 0)), "robots.count");
        assert_eq!(
            field_of(with_value("patches.outer_x_m", 0.2)),
            "patches.outer_x_m"
        );
    }

    #[test]
    fn a_refusal_names_the_field_its_range_and_the_value() {
        assert_eq!(
            message_of(with_value("model.sigma", -0.1)),
            "model.sigma: must be a finite number in (0, 10000] (got -0.1)"
        );
        assert_eq!(
            message_of(with_value("model.q0", 2e12)),
            "model.q0: must be a finite number in (0, 1000000000000] (got 2000000000000)"
        );
        assert_eq!(
            message_of(with_value("arena.half_width_m", 1e7)),
            "arena.half_width_m: must be a finite number in (0, 1000] (got 10000000)"
        );
        assert_eq!(
            message_of(with_value("dt_s", 2.0)),
            "dt_s: must be a finite number in (0, 1] (got 2)"
        );
        assert_eq!(
            message_of(with_value("duration_s", 1e308)),
            "duration_s: must be a finite number in (0, 1000000000] (got 1e308)"
        );
        assert_eq!(
            message_of(with_value("model.k", -1e-9)),
            "model.k: must be a finite number in (0, 10000] (got -1e-9)",
            "a tiny value is not a string of zeros either"
        );
        assert_eq!(
            message_of(with_value("robots.count", 0)),
            "robots.count: must be 1 to 10000 (got 0)"
        );
        let mut s = Scenario::default_scenario();
        s.robots.overrides.push(RobotOverride {
            id: 0,
            speed_max_mps: Some(-1.0),
            ..RobotOverride::default()
        });
        assert_eq!(
            s.validate().expect_err("accepted").to_string(),
            "robots.overrides[0].speed_max_mps: must be a finite number >= 0 (got -1)"
        );
        s.robots.overrides[0].speed_max_mps = Some(101.0);
        assert_eq!(
            s.validate().expect_err("accepted").to_string(),
            "robots.overrides[0].speed_max_mps: must be at most 100 (got 101)"
        );
        s.robots.overrides[0].speed_max_mps = Some(0.0);
        assert_eq!(s.validate(), Ok(()), "a robot may be told to stand still");
    }

    /// The field and the line of a refusal serde made.
    fn refused_at(r: Result<Scenario, ScenarioError>) -> (String, String, Option<usize>) {
        match r {
            Err(ScenarioError::Refused {
                field,
                reason,
                line,
            }) => (field, reason, line),
            other => panic!("expected a refused field, got {other:?}"),
        }
    }

    #[test]
    fn unknown_fields_choices_and_wrong_types_are_refused_naming_the_field() {
        let (field, reason, _) = refused_at(with(|t| {
            section(t, "model").insert("sigmaa".into(), 0.1.into());
        }));
        assert_eq!(field, "model.sigmaa");
        assert!(reason.contains("expected one of `d`"), "{reason}");
        let (field, reason, _) = refused_at(with_value("model.d", "one"));
        assert_eq!(field, "model.d");
        assert!(reason.contains("expected a number"), "{reason}");
        let (field, reason, _) = refused_at(with_value("robots.count", -3));
        assert_eq!(field, "robots.count");
        assert!(reason.contains("-3"), "{reason}");
        let (field, reason, _) = refused_at(with_value("model.policy", "greedy"));
        assert_eq!(field, "model.policy");
        assert!(reason.contains("`nod`"), "{reason}");
        let (field, _, _) = refused_at(with(|t| {
            section(t, "robots").remove("count");
        }));
        assert_eq!(field, "robots.count");
        // From a file's text, the line the value is on.
        let text = DEFAULT_SCENARIO_TOML.replacen("count = 12", "count = -3", 1);
        let line = text
            .lines()
            .position(|l| l.contains("count = -3"))
            .expect("there")
            + 1;
        let err = Scenario::from_toml(&text).expect_err("a negative count");
        assert_eq!(refused_at(Err(err.clone())).2, Some(line));
        assert!(
            err.to_string().starts_with("robots.count: ")
                && err.to_string().ends_with(&format!("(line {line})")),
            "{err}"
        );
        // Text that is not TOML is a parse error, with its line.
        let err = Scenario::from_toml("name = \"x\"\n[model\n").expect_err("not TOML");
        assert!(
            matches!(err, ScenarioError::Parse(_)) && err.to_string().contains("line 2"),
            "{err}"
        );
    }

    #[test]
    fn times_after_the_end_are_refused_unless_the_run_is_shortened_from_outside() {
        let s = Scenario::default_scenario();
        assert_eq!(s.trash.events[0].t_s, 60.0);
        let mut late = s.clone();
        late.duration_s = 50.0;
        assert_eq!(
            late.validate()
                .expect_err("an event after the end")
                .to_string(),
            "trash.events[0].t_s: must be within the run, at most duration_s = 50 s (got 60)"
        );
        let mut late = s.clone();
        late.report.snapshot_times_s = vec![0.0, 120.0, 130.0];
        assert_eq!(
            field_of(late.validate().map(|()| late.clone())),
            "report.snapshot_times_s[2]"
        );
        let mut late = s.clone();
        late.signals.push(Signal {
            t_s: 121.0,
            robot: 0,
            u: 1.0,
        });
        assert_eq!(
            field_of(late.validate().map(|()| late.clone())),
            "signals[0].t_s"
        );
        // `--duration 50`: the shorter run leaves the event out, and is valid.
        let short = s.clone().with_duration(50.0);
        assert!(short.trash.events.is_empty());
        assert_eq!(short.validate(), Ok(()));
        assert_eq!(
            s.clone().with_duration(60.0).trash.events.len(),
            1,
            "at the end is within"
        );
    }

    #[test]
    fn the_policy_is_nod_unless_set_and_a_robot_may_have_its_own() {
        let s = Scenario::default_scenario();
        assert_eq!(s.model.policy, Policy::Nod);
        let mut s = with_value("model.policy", "threshold").expect("valid");
        assert_eq!(s.model_for(3).policy, Policy::Threshold);
        s.robots.overrides.push(RobotOverride {
            id: 3,
            policy: Some(Policy::Fixed),
            ..RobotOverride::default()
        });
        assert_eq!(s.model_for(3).policy, Policy::Fixed);
        assert_eq!(s.model_for(2).policy, Policy::Threshold);
        let err = message_of(with_value("model.policy", "greedy"));
        assert!(
            err.contains("greedy") && err.contains("response-threshold"),
            "{err}"
        );
        assert_eq!(
            message_of(with_value("model.random_rate_per_s", -0.5)),
            "model.random_rate_per_s: must be a finite number >= 0 (got -0.5)"
        );
        assert_eq!(
            field_of(with_value("model.response_theta", 0.0)),
            "model.response_theta"
        );
    }

    /// The default scenario with `[links.observations]` set to `fields`.
    fn with_observation_loss(fields: &[(&str, toml::Value)]) -> Result<Scenario, ScenarioError> {
        with(|t| {
            let observations: toml::Table = fields
                .iter()
                .map(|(k, v)| (k.to_string(), v.clone()))
                .collect();
            let mut links = toml::Table::new();
            links.insert("observations".into(), observations.into());
            links.insert("delay_ticks".into(), 2.into());
            t.insert("links".into(), links.into());
        })
    }

    #[test]
    fn links_are_perfect_unless_set_and_their_probabilities_are_checked() {
        assert!(!Scenario::default_scenario().links.active());
        let s = with_observation_loss(&[("model", "bernoulli".into()), ("loss", 0.25.into())])
            .expect("valid");
        assert_eq!(s.links.observations, Loss::Bernoulli { loss: 0.25 });
        assert_eq!((s.links.commands, s.links.delay_ticks), (Loss::None, 2));
        let bad = |edit: fn(&mut Links)| {
            let mut s = Scenario::default_scenario();
            edit(&mut s.links);
            s.validate().expect_err("accepted").to_string()
        };
        assert_eq!(
            bad(|l| l.commands = Loss::Bernoulli { loss: 1.5 }),
            "links.commands.loss: must be a probability in [0, 1] (got 1.5)"
        );
        assert!(bad(|l| l.observations = Loss::GilbertElliott {
            p_good_to_bad: 0.1,
            p_bad_to_good: f64::NAN,
            loss_good: 0.0,
            loss_bad: 1.0
        })
        .starts_with("links.observations.p_bad_to_good"));
        assert!(bad(|l| l.delay_ticks = 5000).starts_with("links.delay_ticks"));
        let err = with_observation_loss(&[("model", "bernoulli".into()), ("los", 0.25.into())])
            .expect_err("a typo accepted");
        assert!(err.to_string().contains("los"), "{err}");
        let err =
            with_observation_loss(&[("model", "bernoulli".into()), ("loss_bad", 0.25.into())])
                .expect_err("a field of another model accepted");
        assert!(
            err.to_string()
                .contains("loss_bad is not a value of model bernoulli"),
            "{err}"
        );
        let err = with_observation_loss(&[("model", "gilbert-elliott".into())])
            .expect_err("a model without its values accepted");
        assert!(
            err.to_string()
                .contains("model gilbert-elliott needs p_good_to_bad"),
            "{err}"
        );
        // The scenario, links included, goes through TOML and back unchanged.
        let mut s = Scenario::default_scenario();
        s.links.commands = Loss::GilbertElliott {
            p_good_to_bad: 0.1,
            p_bad_to_good: 0.5,
            loss_good: 0.0,
            loss_bad: 1.0,
        };
        let text = toml::to_string(&s).expect("serializes");
        assert_eq!(Scenario::from_toml(&text), Ok(s));
    }

    #[test]
    fn a_name_is_safe_as_a_file_name_and_never_a_flag() {
        for bad in ["-x", "../../x", "a/b", "..", ".hidden", "a b", "", "née"] {
            let m = message_of(with_value("name", bad));
            assert!(
                m.starts_with("name: must be 1 to 64 ASCII letters"),
                "{bad:?}: {m}"
            );
        }
        let m = message_of(with_value("name", "x".repeat(65)));
        assert!(m.starts_with("name: "), "{m}");
        for good in ["default", "fig-5_a.v2", "0", "N1000"] {
            assert_eq!(with_value("name", good).expect(good).name, good);
        }
    }

    #[test]
    fn trash_initial_takes_exactly_two_counts() {
        for counts in [vec![5, 5, 5], vec![5]] {
            let n = counts.len();
            let e = with(|t| {
                section(t, "trash").insert("initial".into(), counts.into());
            })
            .expect_err("a count dropped or made up");
            assert!(
                e.to_string().contains(&format!(
                    "trash.initial: expected 2 counts, one per patch (got {n})"
                )),
                "{e}"
            );
        }
        let s = with(|t| {
            section(t, "trash").insert("initial".into(), vec![7, 3].into());
        })
        .expect("two counts");
        assert_eq!(s.trash.initial, [7, 3]);
    }

    #[test]
    fn a_run_shorter_than_one_tick_is_refused() {
        assert_eq!(
            message_of(with_value("duration_s", 0.01)),
            "duration_s: must be at least one tick, dt_s = 0.05 s (got 0.01)"
        );
        // One tick, with what the default holds past it dropped, as a run shortened from
        // outside drops it.
        let one = Scenario::default_scenario().with_duration(0.05);
        one.validate().expect("one tick");
        assert_eq!(one.ticks(), 1);
    }

    #[test]
    fn every_list_and_count_has_a_bound_checked_before_the_run() {
        let mut s = Scenario::default_scenario();
        let event = s.trash.events[0];
        s.trash.events = vec![event; MAX_TRASH_EVENTS + 1];
        assert_eq!(
            s.validate().expect_err("accepted").to_string(),
            "trash.events: at most 1000 events (got 1001)"
        );
        // Each count within its own bound, their sum not.
        let mut s = Scenario::default_scenario();
        s.trash.events = vec![
            TrashEvent {
                count: MAX_PIECES,
                ..event
            };
            5
        ];
        assert_eq!(
            s.validate().expect_err("accepted").to_string(),
            "trash: at most 1000000 pieces in all, initial and every event's (got 5000060)"
        );
        s.trash.events.truncate(1);
        s.trash.events[0].count = MAX_PIECES - 60;
        assert_eq!(s.validate(), Ok(()));
        assert_eq!(s.pieces_total(), MAX_PIECES_TOTAL);
        let mut s = Scenario::default_scenario();
        s.report.robots = vec![0; 12_000_000];
        assert_eq!(
            s.validate().expect_err("accepted").to_string(),
            "report.robots: at most 20 robots (got 12000000)"
        );
        s.report.robots = vec![1, 2, 1];
        assert_eq!(
            s.validate().expect_err("accepted").to_string(),
            "report.robots[2]: robot 1 listed twice"
        );
        let mut s = Scenario::default_scenario();
        s.report.snapshot_times_s = vec![1.0; MAX_REPORT_LIST + 1];
        assert!(s
            .validate()
            .expect_err("accepted")
            .to_string()
            .starts_with("report.snapshot_times_s: at most 20 times"));
        let mut s = Scenario::default_scenario();
        let signal = Signal {
            t_s: 1.0,
            robot: 0,
            u: 1.0,
        };
        s.signals = vec![signal; MAX_SIGNALS + 1];
        assert!(s
            .validate()
            .expect_err("accepted")
            .to_string()
            .starts_with("signals: at most 10000 signals"));
        let mut s = Scenario::default_scenario();
        s.robots.overrides = (0..13)
            .map(|id| RobotOverride {
                id: id % 12,
                ..RobotOverride::default()
            })
            .collect();
        assert_eq!(
            s.validate().expect_err("accepted").to_string(),
            "robots.overrides: at most 12 overrides, one per robot (got 13)"
        );
    }

    #[test]
    fn d_is_refused_where_the_opinion_s_rk4_sub_steps_are_unstable() {
        // The case: d = 500 at dt_s = 0.05 and 4 sub-steps, h d = 6.25.
        let m = message_of(with_value("model.d", 500.0));
        assert_eq!(
            m,
            "model.d: d * dt_s / substeps must be at most 2.78, where the agents' RK4 \
             sub-steps of the opinion stay stable (got 500 * 0.05 / 4 = 6.25; raise \
             model.substeps to at least 9 or lower dt_s)"
        );
        // The sub-steps it names are enough.
        let s = with(|t| {
            section(t, "model").insert("d".into(), 500.0.into());
            section(t, "model").insert("substeps".into(), 9.into());
        })
        .expect("stable with 9 sub-steps");
        assert!(s.model.d * s.dt_s / f64::from(s.model.substeps) <= MAX_D_STEP);
        assert_eq!(
            message_of(with_value("model.sigma", 1e-7)),
            "model.sigma: must be at least 0.000001 (got 0.0000001)"
        );
    }

    #[test]
    fn event_times_map_to_the_first_tick_at_or_after_them() {
        let s = Scenario::default_scenario();
        assert_eq!(s.tick_at(0.0), 0);
        assert_eq!(s.tick_at(20.0), 400);
        assert_eq!(s.tick_at(20.01), 401);
    }
}
