//! `nodswarm analyze thresholds|pitchfork|diagram|sensitivity|safety-filter --json`: the
//! parameters checked by the lab's `Model::params` (the binary's messages, named by its
//! flags) and the lab's JSON values, the ones the binary prints, as text.

use nodswarm_agent_core::analysis::Params;
use nodswarm_lab::analyze::{Diagram, DiagramParam, Model};
use pyo3::prelude::*;

use crate::errors::{to_py, usage};

/// The model's parameters as `analyze` takes them (one argument per flag), checked.
#[allow(clippy::too_many_arguments)]
fn params(
    d: f64,
    u: f64,
    b: f64,
    kx: f64,
    kz: f64,
    k: f64,
    sigma: f64,
    rho: f64,
) -> PyResult<Params> {
    model(d, u, b, kx, kz, k, sigma, rho)
        .params()
        .map_err(to_py)
}

/// The model as `analyze` takes it (one argument per flag), unchecked, for `--json`.
#[allow(clippy::too_many_arguments)]
fn model(d: f64, u: f64, b: f64, kx: f64, kz: f64, k: f64, sigma: f64, rho: f64) -> Model {
    Model {
        d,
        u,
        b,
        kx,
        kz,
        k,
        sigma,
        rho,
        json: true,
        out: None,
    }
}

/// `nodswarm analyze thresholds --json`: the fold points of b = B(z) and which are the
/// switches, as JSON text.
#[pyfunction]
#[allow(clippy::too_many_arguments)]
#[pyo3(signature = (d=1.0, u=1.3, kx=3.0, kz=2.0, k=10.0, sigma=0.1, rho=0.5))]
pub fn thresholds_json(
    d: f64,
    u: f64,
    kx: f64,
    kz: f64,
    k: f64,
    sigma: f64,
    rho: f64,
) -> PyResult<String> {
    let p = params(d, u, 0.0, kx, kz, k, sigma, rho)?;
    Ok(nodswarm_lab::analyze::thresholds_json(&p).to_string())
}

/// `nodswarm analyze pitchfork --json`: the pitchfork of (0, 0) at u* = d, its cubic
/// coefficient three ways and its type, as JSON text.
#[pyfunction]
#[allow(clippy::too_many_arguments)]
#[pyo3(signature = (d=1.0, u=1.3, kx=3.0, kz=2.0, k=10.0, sigma=0.1, rho=0.5))]
pub fn pitchfork_json(
    d: f64,
    u: f64,
    kx: f64,
    kz: f64,
    k: f64,
    sigma: f64,
    rho: f64,
) -> PyResult<String> {
    let p = params(d, u, 0.0, kx, kz, k, sigma, rho)?;
    Ok(nodswarm_lab::analyze::pitchfork_json(&p).to_string())
}

/// `nodswarm analyze diagram --param PARAM --from FROM --to TO --steps STEPS --json`:
/// every equilibrium at each of `steps` values of `param` ("u", "b" or "kx"), with its
/// stability, as JSON text; the same checks and messages as the binary's. The GIL is
/// released while it runs.
#[pyfunction]
#[allow(clippy::too_many_arguments)]
#[pyo3(signature = (param, from_, to, steps=400, d=1.0, u=1.3, b=0.0, kx=3.0, kz=2.0, k=10.0, sigma=0.1, rho=0.5))]
pub fn diagram_json(
    py: Python<'_>,
    param: &str,
    from_: f64,
    to: f64,
    steps: usize,
    d: f64,
    u: f64,
    b: f64,
    kx: f64,
    kz: f64,
    k: f64,
    sigma: f64,
    rho: f64,
) -> PyResult<String> {
    let param = match param {
        "u" => DiagramParam::U,
        "b" => DiagramParam::B,
        "kx" => DiagramParam::Kx,
        _ => {
            return Err(usage(format!(
                "--param: value {param:?} is not one of \"u\", \"b\", \"kx\""
            )))
        }
    };
    let diagram = Diagram {
        model: model(d, u, b, kx, kz, k, sigma, rho),
        param,
        from: from_,
        to,
        steps,
    };
    py.allow_threads(|| nodswarm_lab::analyze::diagram_json(&diagram))
        .map(|v| v.to_string())
        .map_err(to_py)
}

/// `nodswarm analyze sensitivity --json`: db*/du and db*/dK_x at the switching fold, by
/// finite differences and by the implicit function theorem, as JSON text; a
/// `ValueError` if the model has no switching fold.
#[pyfunction]
#[allow(clippy::too_many_arguments)]
#[pyo3(signature = (d=1.0, u=1.3, kx=3.0, kz=2.0, k=10.0, sigma=0.1, rho=0.5))]
pub fn sensitivity_json(
    d: f64,
    u: f64,
    kx: f64,
    kz: f64,
    k: f64,
    sigma: f64,
    rho: f64,
) -> PyResult<String> {
    let p = params(d, u, 0.0, kx, kz, k, sigma, rho)?;
    nodswarm_lab::analyze::sensitivity_json(&p)
        .map(|v| v.to_string())
        .map_err(to_py)
}

/// `nodswarm analyze safety-filter --scene SCENE --json` on the scene in the JSON text
/// `scene` (named `source` in errors): the safe velocities and the infeasible solves, as
/// JSON text.
#[pyfunction]
#[pyo3(signature = (scene, source="<scene>"))]
pub fn safety_filter_json(scene: &str, source: &str) -> PyResult<String> {
    nodswarm_lab::analyze::safety_filter_json(scene, source)
        .map(|v| v.to_string())
        .map_err(to_py)
}
