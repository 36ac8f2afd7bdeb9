//! `nodswarm.Scenario`: a scenario, always valid, whose fields are read and set by their
//! dotted names in the scenario file (`model.u`, `trash.initial[1]`,
//! `robots.overrides[0].x_m`). A value set is put into the scenario's TOML and the whole
//! is read back as the file would be (`Scenario::from_toml`), so it is refused with the
//! message the CLI gives for the same value in a file, and the scenario keeps its old
//! value.

use std::fmt;
use std::path::PathBuf;

use nodswarm_world_core::{Scenario as Inner, ScenarioError};
use pyo3::exceptions::{PyKeyError, PyTypeError};
use pyo3::prelude::*;
use pyo3::types::{PyBool, PyDict, PyFloat, PyInt, PyList, PyString, PyTuple};

use crate::errors::{to_py, usage};

/// One step of a dotted field name: a table's key or an array's index.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Segment {
    Key(String),
    Index(usize),
}

/// A field's dotted name, parsed: `robots.overrides[0].x_m` is
/// `[Key(robots), Key(overrides), Index(0), Key(x_m)]`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct FieldPath(pub Vec<Segment>);

impl FieldPath {
    /// Parses `name`; the reason in words if it is not a dotted name.
    pub fn parse(name: &str) -> Result<Self, String> {
        let bad = |why: &str| format!("{name:?} is not a field name: {why}");
        let mut segments = Vec::new();
        for part in name.split('.') {
            let (key, mut rest) = part.split_at(part.find('[').unwrap_or(part.len()));
            if key.is_empty() {
                return Err(bad("an empty part"));
            }
            segments.push(Segment::Key(key.to_owned()));
            while !rest.is_empty() {
                let close = rest.find(']').ok_or_else(|| bad("a [ without its ]"))?;
                let index = rest[1..close]
                    .parse::<usize>()
                    .map_err(|_| bad("an index that is not a whole number >= 0"))?;
                segments.push(Segment::Index(index));
                rest = &rest[close + 1..];
                if !rest.is_empty() && !rest.starts_with('[') {
                    return Err(bad("text after an index"));
                }
            }
        }
        Ok(FieldPath(segments))
    }

    /// The value at this path in `root`, if there is one.
    pub fn get<'a>(&self, root: &'a toml::Value) -> Option<&'a toml::Value> {
        self.0.iter().try_fold(root, |v, s| match s {
            Segment::Key(k) => v.as_table()?.get(k),
            Segment::Index(i) => v.as_array()?.get(*i),
        })
    }

    /// Puts `value` at this path in `root`: the path's parent must exist; its last key
    /// may be new (the scenario's reading then says whether the field exists).
    pub fn set(&self, root: &mut toml::Value, value: toml::Value) -> Result<(), String> {
        let (last, parents) = self.0.split_last().ok_or("an empty name")?;
        let mut at = root;
        for s in parents {
            at = match s {
                Segment::Key(k) => at.as_table_mut().and_then(|t| t.get_mut(k)),
                Segment::Index(i) => at.as_array_mut().and_then(|a| a.get_mut(*i)),
            }
            .ok_or_else(|| format!("{self} is not in the scenario"))?;
        }
        match (last, at) {
            (Segment::Key(k), toml::Value::Table(t)) => {
                t.insert(k.clone(), value);
                Ok(())
            }
            (Segment::Index(i), toml::Value::Array(a)) if *i < a.len() => {
                a[*i] = value;
                Ok(())
            }
            (Segment::Index(i), toml::Value::Array(a)) if *i == a.len() => {
                a.push(value);
                Ok(())
            }
            _ => Err(format!("{self} is not in the scenario")),
        }
    }
}

impl fmt::Display for FieldPath {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        for (i, s) in self.0.iter().enumerate() {
            match s {
                Segment::Key(k) if i == 0 => write!(f, "{k}")?,
                Segment::Key(k) => write!(f, ".{k}")?,
                Segment::Index(n) => write!(f, "[{n}]")?,
            }
        }
        Ok(())
    }
}

/// A refusal as the CLI words it for a scenario given whole (a file, or `--agents` and
/// the like): `scenario: FIELD: REASON`. The line is left out: it would be a line of the
/// text made from the values, not of a file the user wrote.
fn refusal(e: ScenarioError) -> PyErr {
    usage(match e {
        ScenarioError::Refused { field, reason, .. } => format!("scenario: {field}: {reason}"),
        e => format!("scenario: {e}"),
    })
}

/// The scenario in `value` (a TOML table), read and validated as a file would be.
fn from_value(value: &toml::Value) -> PyResult<Inner> {
    let text = toml::to_string(value).map_err(|e| usage(format!("scenario: {e}")))?;
    Inner::from_toml(&text).map_err(refusal)
}

/// A Python value as TOML (which has no null).
fn to_toml(v: &Bound<'_, PyAny>) -> PyResult<toml::Value> {
    if v.is_instance_of::<PyBool>() {
        return Ok(toml::Value::Boolean(v.extract()?));
    }
    if v.is_instance_of::<PyInt>() {
        return Ok(toml::Value::Integer(v.extract()?));
    }
    if v.is_instance_of::<PyFloat>() {
        return Ok(toml::Value::Float(v.extract()?));
    }
    if v.is_instance_of::<PyString>() {
        return Ok(toml::Value::String(v.extract()?));
    }
    if let Ok(d) = v.downcast::<PyDict>() {
        let mut t = toml::Table::new();
        for (k, item) in d.iter() {
            let key: String = k
                .extract()
                .map_err(|_| PyTypeError::new_err("a scenario's keys are strings"))?;
            t.insert(key, to_toml(&item)?);
        }
        return Ok(toml::Value::Table(t));
    }
    if v.is_instance_of::<PyList>() || v.is_instance_of::<PyTuple>() {
        let items = v
            .try_iter()?
            .map(|item| to_toml(&item?))
            .collect::<PyResult<_>>()?;
        return Ok(toml::Value::Array(items));
    }
    Err(PyTypeError::new_err(format!(
        "a scenario value is a bool, int, float, str, list or dict, not {}",
        v.get_type().name()?
    )))
}

/// A TOML value as Python's.
fn to_python<'py>(py: Python<'py>, v: &toml::Value) -> PyResult<Bound<'py, PyAny>> {
    Ok(match v {
        toml::Value::String(s) => s.into_pyobject(py)?.into_any(),
        toml::Value::Integer(i) => i.into_pyobject(py)?.into_any(),
        toml::Value::Float(f) => f.into_pyobject(py)?.into_any(),
        toml::Value::Boolean(b) => b.into_pyobject(py)?.to_owned().into_any(),
        toml::Value::Datetime(d) => d.to_string().into_pyobject(py)?.into_any(),
        toml::Value::Array(a) => {
            let items = a
                .iter()
                .map(|x| to_python(py, x))
                .collect::<PyResult<Vec<_>>>()?;
            PyList::new(py, items)?.into_any()
        }
        toml::Value::Table(t) => {
            let d = PyDict::new(py);
            for (k, x) in t {
                d.set_item(k, to_python(py, x)?)?;
            }
            d.into_any()
        }
    })
}

/// The dotted names of every value in `v` (arrays of tables by index, arrays of values
/// as one field).
fn leaf_names(v: &toml::Value, prefix: &str, out: &mut Vec<String>) {
    match v {
        toml::Value::Table(t) => {
            for (k, x) in t {
                let name = if prefix.is_empty() {
                    k.clone()
                } else {
                    format!("{prefix}.{k}")
                };
                leaf_names(x, &name, out);
            }
        }
        toml::Value::Array(a) if a.iter().any(toml::Value::is_table) => {
            for (i, x) in a.iter().enumerate() {
                leaf_names(x, &format!("{prefix}[{i}]"), out);
            }
        }
        _ => out.push(prefix.to_owned()),
    }
}

/// A nodswarm scenario: the world, the trash, the model and the robots of one run, as in
/// a scenario file (TOML). Always valid: every value set is checked at once with the
/// message the CLI prints for the same value in a file (a `ValueError`).
///
/// Fields go by their dotted names in the file: `s["model.u"]`, `s["model.u"] = 1.4`,
/// `s["trash.initial[1]"]`, `s["robots.overrides[0].x_m"]` (or `s.get(name)` and
/// `s.set(name, value)`). `Scenario.default()` is the built-in default scenario.
#[pyclass(module = "nodswarm", name = "Scenario", eq)]
#[derive(Debug, Clone, PartialEq)]
pub struct Scenario {
    pub inner: Inner,
}

impl Scenario {
    /// The scenario as a TOML value (a table).
    fn value(&self) -> PyResult<toml::Value> {
        toml::Value::try_from(&self.inner)
            .map_err(|e| usage(format!("scenario: cannot serialize: {e}")))
    }
}

#[pymethods]
impl Scenario {
    /// The built-in default scenario (12 robots, two patches, 120 s), as `nodswarm sim`
    /// runs with no `--scenario`.
    #[staticmethod]
    fn default() -> Self {
        Scenario {
            inner: Inner::default_scenario(),
        }
    }

    /// The scenario in the TOML file at `path`, validated as `nodswarm sim --scenario PATH`
    /// reads it (a refusal names the file and the line).
    #[staticmethod]
    fn load(path: PathBuf) -> PyResult<Self> {
        let inner = nodswarm_lab::input::read_scenario(&path).map_err(to_py)?;
        Ok(Scenario { inner })
    }

    /// The scenario in the TOML text `text`, validated.
    #[staticmethod]
    fn from_toml(text: &str) -> PyResult<Self> {
        let inner = Inner::from_toml(text).map_err(|e| usage(format!("scenario: {e}")))?;
        Ok(Scenario { inner })
    }

    /// The scenario in the dict `d`, shaped as the file (`{"model": {"u": 1.3, ...}}`),
    /// every field the file needs present; validated.
    #[staticmethod]
    fn from_dict(d: &Bound<'_, PyDict>) -> PyResult<Self> {
        Ok(Scenario {
            inner: from_value(&to_toml(d.as_any())?)?,
        })
    }

    /// The scenario as TOML text, as `nodswarm sim` writes it into `scenario.toml`;
    /// `Scenario.from_toml(s.to_toml()) == s`.
    fn to_toml(&self) -> PyResult<String> {
        toml::to_string(&self.inner).map_err(|e| usage(format!("scenario: cannot serialize: {e}")))
    }

    /// The scenario as a dict shaped as the file.
    fn to_dict<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        to_python(py, &self.value()?)
    }

    /// The value of the field `name` (dotted, as in the file: `"model.u"`); `KeyError` if
    /// the scenario has no such field (an optional field not set has none).
    fn get<'py>(&self, py: Python<'py>, name: &str) -> PyResult<Bound<'py, PyAny>> {
        let path = FieldPath::parse(name).map_err(PyKeyError::new_err)?;
        let value = self.value()?;
        let found = path
            .get(&value)
            .ok_or_else(|| PyKeyError::new_err(format!("{name} is not in the scenario")))?;
        to_python(py, found)
    }

    /// Sets the field `name` (dotted, as in the file) to `value` and validates the whole
    /// scenario: a value the file could not hold raises `ValueError` with the CLI's
    /// message (`scenario: model.u: ...`), and the scenario keeps its old value.
    fn set(&mut self, name: &str, value: &Bound<'_, PyAny>) -> PyResult<()> {
        let path = FieldPath::parse(name).map_err(PyKeyError::new_err)?;
        let mut root = self.value()?;
        path.set(&mut root, to_toml(value)?)
            .map_err(PyKeyError::new_err)?;
        self.inner = from_value(&root)?;
        Ok(())
    }

    /// Sets several fields at once (`{"duration_s": 20.0, "trash.events": []}`), then
    /// validates the whole: for values that only fit together. On a refusal nothing is
    /// changed.
    fn update(&mut self, values: &Bound<'_, PyDict>) -> PyResult<()> {
        let mut root = self.value()?;
        for (name, value) in values.iter() {
            let name: String = name
                .extract()
                .map_err(|_| PyTypeError::new_err("a field's name is a str"))?;
            let path = FieldPath::parse(&name).map_err(PyKeyError::new_err)?;
            path.set(&mut root, to_toml(&value)?)
                .map_err(PyKeyError::new_err)?;
        }
        self.inner = from_value(&root)?;
        Ok(())
    }

    /// A copy run for `duration_s` instead, as `--duration S` does: the trash events,
    /// signals and snapshot times after the new end are dropped; a bad duration raises
    /// `ValueError` with the CLI's message.
    fn with_duration(&self, duration_s: f64) -> PyResult<Self> {
        let inner = self.inner.clone().with_duration(duration_s);
        inner.validate().map_err(|e| {
            let flag = match &e {
                ScenarioError::Invalid { field, .. } if field == "duration_s" => {
                    " (from --duration)"
                }
                _ => "",
            };
            usage(format!("scenario: {e}{flag}"))
        })?;
        Ok(Scenario { inner })
    }

    /// The dotted names of every field set (`s.keys()` lists what `s[name]` reads).
    fn keys(&self) -> PyResult<Vec<String>> {
        let mut out = Vec::new();
        leaf_names(&self.value()?, "", &mut out);
        Ok(out)
    }

    /// A copy, changed without changing this one.
    fn copy(&self) -> Self {
        self.clone()
    }

    /// How many ticks the run has (duration_s / dt_s).
    #[getter]
    fn ticks(&self) -> u64 {
        self.inner.ticks()
    }

    fn __getitem__<'py>(&self, py: Python<'py>, name: &str) -> PyResult<Bound<'py, PyAny>> {
        self.get(py, name)
    }

    fn __setitem__(&mut self, name: &str, value: &Bound<'_, PyAny>) -> PyResult<()> {
        self.set(name, value)
    }

    fn __contains__(&self, name: &str) -> PyResult<bool> {
        let Ok(path) = FieldPath::parse(name) else {
            return Ok(false);
        };
        Ok(path.get(&self.value()?).is_some())
    }

    fn __copy__(&self) -> Self {
        self.clone()
    }

    fn __deepcopy__(&self, _memo: &Bound<'_, PyAny>) -> Self {
        self.clone()
    }

    fn __repr__(&self) -> String {
        format!(
            "Scenario(name={:?}, seed={}, robots={}, duration_s={})",
            self.inner.name, self.inner.seed, self.inner.robots.count, self.inner.duration_s
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_dotted_name_with_indices_parses_into_its_steps_and_prints_back() {
        let p = FieldPath::parse("robots.overrides[0].x_m").expect("a name");
        assert_eq!(
            p.0,
            vec![
                Segment::Key("robots".into()),
                Segment::Key("overrides".into()),
                Segment::Index(0),
                Segment::Key("x_m".into()),
            ]
        );
        assert_eq!(p.to_string(), "robots.overrides[0].x_m");
        for bad in [
            "",
            "model..u",
            "trash.initial[",
            "trash.initial[-1]",
            "a[0]b",
        ] {
            assert!(FieldPath::parse(bad).is_err(), "{bad:?} accepted");
        }
    }

    #[test]
    fn a_value_set_by_its_name_is_read_back_and_a_missing_parent_is_refused() {
        let mut v: toml::Value =
            toml::from_str("[model]\nu = 1.3\n[trash]\ninitial = [50, 10]\n").expect("TOML");
        let u = FieldPath::parse("model.u").expect("a name");
        u.set(&mut v, toml::Value::Float(1.4)).expect("set");
        assert_eq!(u.get(&v), Some(&toml::Value::Float(1.4)));
        let second = FieldPath::parse("trash.initial[1]").expect("a name");
        assert_eq!(second.get(&v), Some(&toml::Value::Integer(10)));
        second.set(&mut v, toml::Value::Integer(3)).expect("set");
        assert_eq!(second.get(&v), Some(&toml::Value::Integer(3)));
        let err = FieldPath::parse("robots.count")
            .expect("a name")
            .set(&mut v, toml::Value::Integer(3))
            .expect_err("no [robots]");
        assert_eq!(err, "robots.count is not in the scenario");
    }
}
