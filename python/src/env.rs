//! The environment of the lab (`nodswarm_lab::env`) for Python: one world (`Env`), many
//! worlds stepped at once (`VecEnv`) and the agent cores as policies (`PolicyAgent`),
//! their vectors as NumPy arrays. The PettingZoo and Gymnasium classes of
//! `nodswarm.env` wrap these; nothing here steps anything itself.
//!
//! Arrays come in as float64 (any layout, copied) and go out as new float64 or bool
//! arrays, so that a caller may keep what a step returned.

use nodswarm_lab::env::spaces::ActionKind;
use nodswarm_lab::env::{self as lab, Control, OBSERVATION_DIM, OBSERVATION_NAMES};
use nodswarm_protocol::{PatchId, Policy};
use numpy::{PyArray1, PyArrayMethods, PyReadonlyArrayDyn};
use pyo3::prelude::*;
use pyo3::types::PyDict;

use crate::errors::usage;
use crate::scenario::Scenario;

/// `control` by its name, `"velocity"` or `"patch"`.
pub fn control_of(name: &str) -> PyResult<Control> {
    match name {
        "velocity" => Ok(Control::Velocity),
        "patch" => Ok(Control::Patch),
        _ => Err(usage(format!(
            "control {name:?}: must be \"velocity\" (an agent's action is its planar \
             velocity) or \"patch\" (it chooses a patch, NOD's committed motion drives it)"
        ))),
    }
}

fn control_name(control: Control) -> &'static str {
    match control {
        Control::Velocity => "velocity",
        Control::Patch => "patch",
    }
}

/// The policy of `name`, with the message the sweep spec gives for an unknown one.
pub fn policy_of(name: &str) -> PyResult<Policy> {
    Policy::from_name(name).ok_or_else(|| {
        let all: Vec<&str> = Policy::ALL.iter().map(|p| p.name()).collect();
        usage(format!(
            "policy {name:?}: no such policy (one of {})",
            all.join(", ")
        ))
    })
}

/// The values of `array` in row-major order, checked to be `expected` of them.
fn values_of(
    array: &PyReadonlyArrayDyn<'_, f64>,
    expected: usize,
    what: &str,
) -> PyResult<Vec<f64>> {
    let values: Vec<f64> = match array.as_slice() {
        Ok(s) => s.to_vec(),
        Err(_) => array.as_array().iter().copied().collect(),
    };
    if values.len() != expected {
        return Err(usage(format!(
            "{what}: {} values, expected {expected} (shape {:?})",
            values.len(),
            array.as_array().shape()
        )));
    }
    Ok(values)
}

/// A new array of `values` with `shape` (whose product is their length).
fn array<'py, T: numpy::Element + Copy>(
    py: Python<'py>,
    values: &[T],
    shape: &[usize],
) -> PyResult<Bound<'py, PyAny>> {
    Ok(PyArray1::from_slice(py, values)
        .reshape(shape.to_vec())?
        .into_any())
}

/// A space's bounds and kind as a dict: `low`, `high` (lists), `kind` (`"box"` or
/// `"discrete"`), and `names` (box) or `choices` (discrete).
fn space_dict<'py>(
    py: Python<'py>,
    low: &[f64],
    high: &[f64],
    kind: Option<&ActionKind>,
    names: &[&str],
) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    d.set_item("low", low.to_vec())?;
    d.set_item("high", high.to_vec())?;
    match kind {
        Some(ActionKind::Discrete { choices }) => {
            d.set_item("kind", "discrete")?;
            d.set_item("choices", choices.clone())?;
        }
        Some(ActionKind::Continuous { names }) => {
            d.set_item("kind", "box")?;
            d.set_item("names", names.clone())?;
        }
        None => {
            d.set_item("kind", "box")?;
            d.set_item("names", names.to_vec())?;
        }
    }
    Ok(d)
}

/// One world of a scenario, each robot an agent (the lab's `Env`).
#[pyclass(module = "nodswarm._core", name = "Env")]
#[derive(Debug)]
pub struct PyEnv {
    inner: lab::Env,
}

#[pymethods]
impl PyEnv {
    /// The world of `scenario` under `control` (`"velocity"` or `"patch"`); kills drawn
    /// at resets happen at `kill_at_s` (half the duration without it).
    #[new]
    #[pyo3(signature = (scenario, control="velocity", kill_at_s=None))]
    fn new(scenario: &Scenario, control: &str, kill_at_s: Option<f64>) -> PyResult<Self> {
        let mut inner = lab::Env::new(&scenario.inner, control_of(control)?).map_err(to_value)?;
        if let Some(at) = kill_at_s {
            inner = inner.with_kill_at_s(at).map_err(to_value)?;
        }
        Ok(PyEnv { inner })
    }

    /// Starts an episode with `seed` (without one: the scenario's at the first reset,
    /// then one more than the last), killing round(`kill_share` n) robots drawn from the
    /// seed if given. Returns `(observations (n, 8), observed (n,))`.
    #[pyo3(signature = (seed=None, kill_share=None))]
    fn reset<'py>(
        &mut self,
        py: Python<'py>,
        seed: Option<u64>,
        kill_share: Option<f64>,
    ) -> PyResult<(Bound<'py, PyAny>, Bound<'py, PyAny>)> {
        let o = self.inner.reset(seed, kill_share).map_err(to_value)?;
        let n = self.inner.n_robots();
        Ok((
            array(py, &o.values, &[n, OBSERVATION_DIM])?,
            array(py, &o.observed, &[n])?,
        ))
    }

    /// Applies `actions` (`(n, 2)` velocities or `(n,)` patches, float64) and steps the
    /// world one tick. Returns `(observations, observed, rewards, terminated,
    /// truncated)`, one row or value per robot.
    #[allow(clippy::type_complexity)]
    fn step<'py>(
        &mut self,
        py: Python<'py>,
        actions: PyReadonlyArrayDyn<'py, f64>,
    ) -> PyResult<(
        Bound<'py, PyAny>,
        Bound<'py, PyAny>,
        Bound<'py, PyAny>,
        Bound<'py, PyAny>,
        Bound<'py, PyAny>,
    )> {
        let n = self.inner.n_robots();
        let expected = n * self.inner.control().action_dim();
        let actions = values_of(&actions, expected, "actions")?;
        let s = self.inner.step(&actions).map_err(to_value)?;
        Ok((
            array(py, &s.observations.values, &[n, OBSERVATION_DIM])?,
            array(py, &s.observations.observed, &[n])?,
            array(py, &s.rewards, &[n])?,
            array(py, &s.terminated, &[n])?,
            array(py, &s.truncated, &[n])?,
        ))
    }

    /// Every robot's observation bounds: a dict of `low`, `high`, `kind`, `names`.
    fn observation_space<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let s = self.inner.observation_space();
        space_dict(py, &s.low, &s.high, None, &s.names)
    }

    /// Robot `id`'s action bounds: a dict of `low`, `high`, `kind`, and `names` or
    /// `choices`.
    fn action_space<'py>(&self, py: Python<'py>, id: u32) -> PyResult<Bound<'py, PyDict>> {
        if id as usize >= self.inner.n_robots() {
            return Err(usage(format!(
                "robot {id}: the scenario has {} robots",
                self.inner.n_robots()
            )));
        }
        let s = self.inner.action_space(id);
        space_dict(py, &s.low, &s.high, Some(&s.kind), &[])
    }

    #[getter]
    fn n_robots(&self) -> usize {
        self.inner.n_robots()
    }

    #[getter]
    fn control(&self) -> &'static str {
        control_name(self.inner.control())
    }

    /// The seed of the current episode.
    #[getter]
    fn seed(&self) -> u64 {
        self.inner.seed()
    }

    /// The world's tick now.
    #[getter]
    fn tick(&self) -> u64 {
        self.inner.world().tick()
    }

    /// The scenario's number of ticks.
    #[getter]
    fn ticks(&self) -> u64 {
        self.inner.scenario().ticks()
    }

    /// Whether the episode has ended (its duration reached, or every robot killed).
    #[getter]
    fn is_over(&self) -> bool {
        self.inner.is_over()
    }

    /// The current episode's kill: `(tick, [robot ids])`, or None.
    #[getter]
    fn kill(&self) -> Option<(u64, Vec<u32>)> {
        self.inner.kill().map(|(t, ids)| (t, ids.to_vec()))
    }

    /// The world's true positions now, `(n, 2)` in m (the observations carry the
    /// measured ones).
    fn positions<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        let xy: Vec<f64> = (self.inner.world().snapshot().robots.iter())
            .flat_map(|r| [r.position.x, r.position.y])
            .collect();
        array(py, &xy, &[self.inner.n_robots(), 2])
    }

    /// Pieces of trash left in each patch, `[patch 1, patch 2]`.
    fn trash_left(&self) -> [u64; 2] {
        let world = self.inner.world();
        PatchId::ALL.map(|p| world.trash(p).len() as u64)
    }

    /// The scenario, with the current episode's seed.
    #[getter]
    fn scenario(&self) -> Scenario {
        Scenario {
            inner: self.inner.scenario().clone(),
        }
    }

    /// The agent core of robot `id` in the current episode as a policy: `policy` by its
    /// name, or the robot's own in the scenario without one.
    #[pyo3(signature = (id, policy=None))]
    fn policy_agent(&self, id: u32, policy: Option<&str>) -> PyResult<PyPolicyAgent> {
        let grant = self.inner.grant(id).ok_or_else(|| {
            usage(format!(
                "robot {id}: the scenario has {} robots",
                self.inner.n_robots()
            ))
        })?;
        let policy = policy.map(policy_of).transpose()?;
        let inner = lab::PolicyAgent::new(grant, policy).map_err(to_value)?;
        Ok(PyPolicyAgent { inner })
    }

    fn __repr__(&self) -> String {
        format!(
            "Env({:?}, control={:?}, robots={}, seed={}, tick={})",
            self.inner.scenario().name,
            control_name(self.inner.control()),
            self.inner.n_robots(),
            self.inner.seed(),
            self.inner.world().tick()
        )
    }
}

/// A bad action, seed or share is the caller's value: a `ValueError` with the lab's
/// message.
fn to_value(e: anyhow::Error) -> PyErr {
    usage(format!("{e:#}"))
}

/// One robot's agent core as a policy from its observation to its action (the lab's
/// `PolicyAgent`).
#[pyclass(module = "nodswarm._core", name = "PolicyAgent")]
#[derive(Debug)]
pub struct PyPolicyAgent {
    inner: lab::PolicyAgent,
}

#[pymethods]
impl PyPolicyAgent {
    /// The velocity `[vx, vy]` the agent core commands for `observation` (one robot's 8
    /// values, as received this tick).
    fn act(&mut self, observation: PyReadonlyArrayDyn<'_, f64>) -> PyResult<[f64; 2]> {
        let o = values_of(&observation, OBSERVATION_DIM, "observation")?;
        self.inner.act(&o).map_err(to_value)
    }

    /// The agent core's opinion z now (for a baseline, the sign of its commitment).
    #[getter]
    fn z(&self) -> f64 {
        self.inner.z()
    }
}

/// Many independent worlds of one scenario stepped in one call on every core (the lab's
/// `VecEnv`, Gymnasium's `NEXT_STEP` autoreset).
#[pyclass(module = "nodswarm._core", name = "VecEnv")]
#[derive(Debug)]
pub struct PyVecEnv {
    inner: lab::VecEnv,
    control: Control,
}

/// What a vector's reset or step returns: observations `(E, n, 8)`, then `(E, n)`
/// observed, rewards, terminated and truncated, then `(E,)` autoreset.
type VecOut<'py> = (
    Bound<'py, PyAny>,
    Bound<'py, PyAny>,
    Bound<'py, PyAny>,
    Bound<'py, PyAny>,
    Bound<'py, PyAny>,
    Bound<'py, PyAny>,
);

impl PyVecEnv {
    fn out<'py>(&self, py: Python<'py>) -> PyResult<VecOut<'py>> {
        let b = self.inner.buffers();
        let (e, n) = (self.inner.num_envs(), self.inner.n_robots());
        Ok((
            array(py, &b.observations, &[e, n, OBSERVATION_DIM])?,
            array(py, &b.observed, &[e, n])?,
            array(py, &b.rewards, &[e, n])?,
            array(py, &b.terminated, &[e, n])?,
            array(py, &b.truncated, &[e, n])?,
            array(py, &b.autoreset, &[e])?,
        ))
    }
}

#[pymethods]
impl PyVecEnv {
    /// `num_envs` worlds of `scenario` under `control`, each killing `kill_share` of its
    /// robots at half the duration if given.
    #[new]
    #[pyo3(signature = (scenario, num_envs, control="velocity", kill_share=None))]
    fn new(
        scenario: &Scenario,
        num_envs: usize,
        control: &str,
        kill_share: Option<f64>,
    ) -> PyResult<Self> {
        let control = control_of(control)?;
        let inner =
            lab::VecEnv::new(&scenario.inner, control, num_envs, kill_share).map_err(to_value)?;
        Ok(PyVecEnv { inner, control })
    }

    /// Resets every world to its first episode of base `seed` (the last one without);
    /// see `step` for what it returns.
    #[pyo3(signature = (seed=None))]
    fn reset<'py>(&mut self, py: Python<'py>, seed: Option<u64>) -> PyResult<VecOut<'py>> {
        let inner = &mut self.inner;
        py.allow_threads(|| inner.reset(seed).map(|_| ()))
            .map_err(to_value)?;
        self.out(py)
    }

    /// Steps every world on its actions (`(E, n, 2)` or `(E, n)`), with the GIL
    /// released. Returns `(observations, observed, rewards, terminated, truncated,
    /// autoreset)`.
    fn step<'py>(
        &mut self,
        py: Python<'py>,
        actions: PyReadonlyArrayDyn<'py, f64>,
    ) -> PyResult<VecOut<'py>> {
        let expected = self.inner.num_envs() * self.inner.n_robots() * self.control.action_dim();
        let actions = values_of(&actions, expected, "actions")?;
        let inner = &mut self.inner;
        py.allow_threads(|| inner.step(&actions).map(|_| ()))
            .map_err(to_value)?;
        self.out(py)
    }

    /// The episode each world is in, `(E,)` (0 after a reset).
    fn episodes<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        let e: Vec<u64> = (0..self.inner.num_envs())
            .map(|i| self.inner.episode(i).unwrap_or(0))
            .collect();
        array(py, &e, &[e.len()])
    }

    #[getter]
    fn num_envs(&self) -> usize {
        self.inner.num_envs()
    }

    #[getter]
    fn n_robots(&self) -> usize {
        self.inner.n_robots()
    }

    #[getter]
    fn control(&self) -> &'static str {
        control_name(self.control)
    }
}

/// The names of the observation's components, in order.
pub fn observation_names() -> Vec<&'static str> {
    OBSERVATION_NAMES.to_vec()
}
