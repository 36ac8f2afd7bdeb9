//! `nodswarm analyze ...`: the bifurcation analysis of one agent's coupled model, on the
//! agent's own model code (`nodswarm_agent_core::analysis`). Tables on stdout, or one JSON
//! object with `--json`; `--out DIR` also writes CSV (and plots for `diagram`). It never
//! re-implements the model: every number comes from the agent's own functions.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use nodswarm_agent_core::analysis::{self, Params, PitchforkKind};
use serde_json::json;

use crate::input::UsageError;

/// One analysis of the model (`nodswarm analyze ...`).
#[derive(Debug)]
pub enum Analysis {
    /// Fold (saddle-node) points of the equilibrium curve in b, and which is the switch.
    Thresholds(Model),
    /// The pitchfork at u* = d: its cubic coefficient and type.
    Pitchfork(Model),
    /// Branches of equilibria with stability over one parameter, as CSV and plots.
    Diagram(Diagram),
    /// db*/du and db*/dK_x at the switching fold, two ways.
    Sensitivity(Model),
    /// The world's collision-avoidance filter applied to one scene (JSON).
    SafetyFilter(SafetyFilter),
}

/// The model's parameters as given, unchecked (`Model::params` checks them), and where
/// the results go.
#[derive(Debug, Clone)]
pub struct Model {
    pub d: f64,
    pub u: f64,
    /// Bias b (diagram over u or kx only).
    pub b: f64,
    pub kx: f64,
    pub kz: f64,
    pub k: f64,
    pub sigma: f64,
    pub rho: f64,
    /// One JSON object on stdout instead of a table.
    pub json: bool,
    /// Also write CSV (and plots) into this folder.
    pub out: Option<PathBuf>,
}

/// The safety filter on the scene in the JSON file `scene`.
#[derive(Debug)]
pub struct SafetyFilter {
    pub scene: PathBuf,
    pub json: bool,
}

/// The parameter on a diagram's horizontal axis.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum DiagramParam {
    U,
    B,
    Kx,
}

/// A diagram of the equilibria over `param` from `from` to `to`, in `steps` points.
#[derive(Debug)]
pub struct Diagram {
    pub model: Model,
    pub param: DiagramParam,
    pub from: f64,
    pub to: f64,
    pub steps: usize,
}

impl Model {
    /// The model parameters, each checked with its flag's name.
    pub fn params(&self) -> Result<Params> {
        for (name, v) in [
            ("--d", self.d),
            ("--u", self.u),
            ("--kx", self.kx),
            ("--kz", self.kz),
            ("--k", self.k),
            ("--sigma", self.sigma),
            ("--rho", self.rho),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return Err(
                    UsageError(format!("{name}: must be a finite number > 0 (got {v})")).into(),
                );
            }
        }
        if !self.b.is_finite() {
            return Err(UsageError(format!("--b: must be finite (got {})", self.b)).into());
        }
        Ok(Params {
            d: self.d,
            u: self.u,
            kx: self.kx,
            kz: self.kz,
            k: self.k,
            sigma: self.sigma,
            rho: self.rho,
        })
    }
}

#[derive(serde::Deserialize)]
#[serde(deny_unknown_fields)]
struct Scene {
    safety_radius_m: f64,
    barrier_gain: f64,
    robots: Vec<SceneRobot>,
    #[serde(default)]
    arena: Option<SceneArena>,
    #[serde(default)]
    class_k: nodswarm_world_core::safety::ClassK,
    /// Default: every pair counts.
    #[serde(default)]
    sensing_radius_m: Option<f64>,
}

#[derive(serde::Deserialize)]
#[serde(deny_unknown_fields)]
struct SceneRobot {
    p: [f64; 2],
    v_cmd: [f64; 2],
    speed_max_mps: f64,
}

#[derive(serde::Deserialize)]
#[serde(deny_unknown_fields)]
struct SceneArena {
    half_width_m: f64,
    half_height_m: f64,
}

/// A scene's commands and what the safety filter makes of them.
struct Filtered {
    cmds: Vec<nalgebra::Vector2<f64>>,
    out: nodswarm_world_core::safety::Filtered,
}

/// The scene in the JSON `text` (from `source`, named in errors as `--scene SOURCE`)
/// checked, and the world's safety filter applied to it.
fn filter_scene(text: &str, source: &str) -> Result<Filtered> {
    use nalgebra::Vector2;
    let scene: Scene =
        serde_json::from_str(text).map_err(|e| UsageError(format!("--scene {source}: {e}")))?;
    let bad = |field: String, why: &str| -> anyhow::Error {
        UsageError(format!("scene: {field}: {why}")).into()
    };
    let pos = |v: f64| v.is_finite() && v > 0.0;
    if !pos(scene.safety_radius_m) {
        return Err(bad("safety_radius_m".into(), "must be a finite number > 0"));
    }
    if !pos(scene.barrier_gain) {
        return Err(bad("barrier_gain".into(), "must be a finite number > 0"));
    }
    for (i, r) in scene.robots.iter().enumerate() {
        if !(r.p.iter().chain(&r.v_cmd).all(|v| v.is_finite())) {
            return Err(bad(format!("robots[{i}]"), "p and v_cmd must be finite"));
        }
        if !(r.speed_max_mps.is_finite() && r.speed_max_mps >= 0.0) {
            return Err(bad(
                format!("robots[{i}].speed_max_mps"),
                "must be a finite number >= 0",
            ));
        }
    }
    let sensing = scene.sensing_radius_m.unwrap_or(1e9);
    if sensing.is_nan() || sensing < scene.safety_radius_m {
        return Err(bad(
            "sensing_radius_m".into(),
            "must be at least safety_radius_m",
        ));
    }
    let params = nodswarm_world_core::safety::SafetyParams {
        safety_radius_m: scene.safety_radius_m,
        barrier_gain: scene.barrier_gain,
        class_k: scene.class_k,
        sensing_radius_m: sensing,
        arena: scene.arena.map(|a| (a.half_width_m, a.half_height_m)),
    };
    let positions: Vec<_> = scene
        .robots
        .iter()
        .map(|r| Vector2::new(r.p[0], r.p[1]))
        .collect();
    let cmds: Vec<_> = scene
        .robots
        .iter()
        .map(|r| Vector2::new(r.v_cmd[0], r.v_cmd[1]))
        .collect();
    let speeds: Vec<_> = scene.robots.iter().map(|r| r.speed_max_mps).collect();
    let out = nodswarm_world_core::safety::filter(
        &params,
        &positions,
        &cmds,
        &speeds,
        &vec![true; positions.len()],
    );
    Ok(Filtered { cmds, out })
}

/// `analyze safety-filter --json`'s value for the scene in the JSON `text` (see
/// `filter_scene`): the safe velocities and the count of infeasible solves.
pub fn safety_filter_json(text: &str, source: &str) -> Result<serde_json::Value> {
    Ok(filtered_json(&filter_scene(text, source)?.out))
}

fn filtered_json(f: &nodswarm_world_core::safety::Filtered) -> serde_json::Value {
    json!({
        "v_safe": f.velocities.iter().map(|v| [v.x, v.y]).collect::<Vec<_>>(),
        "infeasible": f.infeasible,
    })
}

fn safety_filter(a: &SafetyFilter) -> Result<()> {
    let source = a.scene.display().to_string();
    let text = crate::input::read_bounded(&a.scene)
        .map_err(|why| UsageError(format!("--scene {source}: {why}")))?;
    let Filtered { cmds, out: f } = filter_scene(&text, &source)?;
    let value = filtered_json(&f);
    if a.json {
        println!("{value}");
    } else {
        println!("{:>5} {:>22} {:>22}", "robot", "v_cmd", "v_safe");
        for (i, (c, v)) in cmds.iter().zip(&f.velocities).enumerate() {
            println!(
                "{i:>5} {:>10.5} {:>10.5}  {:>10.5} {:>10.5}",
                c.x, c.y, v.x, v.y
            );
        }
        println!("infeasible solves: {}", f.infeasible);
    }
    Ok(())
}

pub fn run(cmd: Analysis) -> Result<()> {
    match cmd {
        Analysis::Thresholds(a) => thresholds(&a),
        Analysis::Pitchfork(a) => pitchfork(&a),
        Analysis::Sensitivity(a) => sensitivity(&a),
        Analysis::Diagram(a) => diagram(&a),
        Analysis::SafetyFilter(a) => safety_filter(&a),
    }
}

fn write_file(dir: &Path, name: &str, text: &str) -> Result<()> {
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    let path = dir.join(name);
    std::fs::write(&path, text).with_context(|| format!("writing {}", path.display()))
}

/// Where one curve goes: a CSV file with its column names, and a plot.
struct CurveFiles<'a> {
    csv: &'a str,
    columns: &'a str,
    plot: &'a str,
    title: String,
    axes: (&'a str, &'a str),
    label: &'a str,
}

/// Writes `points` as CSV and plots them, with `marks` highlighted.
fn write_curve(
    dir: &Path,
    files: &CurveFiles<'_>,
    points: Vec<(f64, f64)>,
    marks: &[(f64, f64)],
) -> Result<()> {
    let mut csv = format!("{}\n", files.columns);
    for (x, y) in &points {
        csv.push_str(&format!("{x},{y}\n"));
    }
    write_file(dir, files.csv, &csv)?;
    crate::plots::lines(
        dir,
        files.plot,
        &files.title,
        files.axes,
        &[crate::plots::Curve {
            label: files.label,
            points,
        }],
        marks,
    )
}

/// `analyze thresholds --json`'s value: the parameters, the folds of b = B(z) and the
/// switches among them.
pub fn thresholds_json(p: &Params) -> serde_json::Value {
    let t = analysis::thresholds(p);
    json!({
        "params": params_json(p),
        "folds": t.folds.iter().map(|f| json!({"z": f.z, "b": f.b})).collect::<Vec<_>>(),
        "switch_down_b": t.switch_down_b,
        "switch_up_b": t.switch_up_b,
    })
}

fn thresholds(a: &Model) -> Result<()> {
    let p = a.params()?;
    let t = analysis::thresholds(&p);
    let value = thresholds_json(&p);
    if let Some(dir) = &a.out {
        let mut csv = String::from("z,b,switch\n");
        for f in &t.folds {
            let sw = Some(f.b) == t.switch_down_b || Some(f.b) == t.switch_up_b;
            csv.push_str(&format!("{},{},{}\n", f.z, f.b, sw));
        }
        write_file(dir, "folds.csv", &csv)?;
        let zmax = t.folds.iter().fold(1.0f64, |m, f| m.max(2.0 * f.z.abs()));
        let curve: Vec<(f64, f64)> = (0..=4000)
            .map(|i| {
                let z = -zmax + 2.0 * zmax * f64::from(i) / 4000.0;
                (p.b_of_z(z), z)
            })
            .collect();
        write_curve(
            dir,
            &CurveFiles {
                csv: "curve.csv",
                columns: "b,z",
                plot: "thresholds",
                title: format!("equilibrium curve b = B(z), {}", describe(&p)),
                axes: ("b", "z"),
                label: "b = B(z)",
            },
            curve,
            &t.folds.iter().map(|f| (f.b, f.z)).collect::<Vec<_>>(),
        )?;
    }
    if a.json {
        println!("{value}");
        return Ok(());
    }
    println!("fold points of b = B(z) ({}):", describe(&p));
    println!("{:>14} {:>14}", "z", "b");
    for f in &t.folds {
        let tag = if Some(f.b) == t.switch_down_b {
            "switch down (z > 0 -> z < 0 as b decreases)"
        } else if Some(f.b) == t.switch_up_b {
            "switch up (z < 0 -> z > 0 as b increases)"
        } else {
            ""
        };
        println!("{:>14.9} {:>14.9}  {tag}", f.z, f.b);
    }
    let show = |v: Option<f64>| v.map_or("none (no switch)".to_owned(), |b| format!("{b:.9}"));
    println!("switch_down_b = {}", show(t.switch_down_b));
    println!("switch_up_b   = {}", show(t.switch_up_b));
    Ok(())
}

/// The model's parameters as the `--json` outputs give them.
pub fn params_json(p: &Params) -> serde_json::Value {
    json!({"d": p.d, "u": p.u, "kx": p.kx, "kz": p.kz, "k": p.k, "sigma": p.sigma, "rho": p.rho})
}

fn describe(p: &Params) -> String {
    format!(
        "d {}, u {}, K_x {}, K_z {}, k {}, sigma {}, rho {}",
        p.d, p.u, p.kx, p.kz, p.k, p.sigma, p.rho
    )
}

fn kind_name(k: PitchforkKind) -> &'static str {
    match k {
        PitchforkKind::Supercritical => "supercritical",
        PitchforkKind::Subcritical => "subcritical",
        PitchforkKind::Degenerate => "degenerate",
    }
}

/// `analyze pitchfork --json`'s value: the parameters, u*, the cubic coefficient three
/// ways and the pitchfork's type.
pub fn pitchfork_json(p: &Params) -> serde_json::Value {
    let pf = analysis::pitchfork(p);
    json!({
        "params": params_json(p),
        "u_star": pf.u_star,
        "cubic": pf.cubic,
        "cubic_closed_form": pf.cubic_closed_form,
        "cubic_paper_printed": pf.cubic_paper_printed,
        "kind": kind_name(pf.kind),
    })
}

fn pitchfork(a: &Model) -> Result<()> {
    let p = a.params()?;
    let pf = analysis::pitchfork(&p);
    let value = pitchfork_json(&p);
    if let Some(dir) = &a.out {
        write_file(
            dir,
            "pitchfork.csv",
            &format!(
                "u_star,cubic,cubic_closed_form,cubic_paper_printed,kind\n{},{},{},{},{}\n",
                pf.u_star,
                pf.cubic,
                pf.cubic_closed_form,
                pf.cubic_paper_printed,
                kind_name(pf.kind)
            ),
        )?;
        // The equilibria around u*, where the type shows.
        let mut rows = Vec::new();
        for i in 0..400 {
            let u = p.d * (0.8 + 0.4 * f64::from(i) / 399.0);
            for e in analysis::equilibria_at(&Params { u, ..p }, 0.0) {
                if e.z.abs() < 5.0 * p.sigma {
                    rows.push((u, e));
                }
            }
        }
        crate::plots::diagram(dir, "u-near-pitchfork", &rows, p.d, true)?;
    }
    if a.json {
        println!("{value}");
        return Ok(());
    }
    println!(
        "pitchfork of (0, 0) at u* = d = {} ({})",
        pf.u_star,
        describe(&p)
    );
    println!("g_zzz (numerical, from g)            {:>14.6}", pf.cubic);
    println!(
        "-2d/K_z - 3K_x(1 - k rho)/sigma^2    {:>14.6}",
        pf.cubic_closed_form
    );
    println!(
        "paper's printed form (.../sigma)     {:>14.6}",
        pf.cubic_paper_printed
    );
    println!("kind: {}", kind_name(pf.kind));
    Ok(())
}

/// The switching fold's sensitivities to u and K_x, by finite differences and by the
/// implicit function theorem.
struct Sensitivity {
    fold: analysis::Fold,
    du_fd: Option<f64>,
    dk_fd: Option<f64>,
    du_ift: f64,
    dk_ift: f64,
}

/// The sensitivities at `p` (an error if the model has no switching fold there).
fn sensitivity_of(p: &Params) -> Result<Sensitivity> {
    let t = analysis::thresholds(p);
    let Some(b_star) = t.switch_down_b else {
        return Err(UsageError(format!("no switching fold for {}", describe(p))).into());
    };
    let fold = *t
        .folds
        .iter()
        .find(|f| f.b == b_star)
        .context("switching fold among the folds")?;
    let switch_of = |q: Params| analysis::thresholds(&q).switch_down_b;
    let fd = |lo: Option<f64>, hi: Option<f64>, h: f64| match (lo, hi) {
        (Some(l), Some(h2)) => Some((h2 - l) / (2.0 * h)),
        _ => None,
    };
    let hu = 1e-5 * p.u;
    let hk = 1e-5 * p.kx;
    Ok(Sensitivity {
        fold,
        du_fd: fd(
            switch_of(Params { u: p.u - hu, ..*p }),
            switch_of(Params { u: p.u + hu, ..*p }),
            hu,
        ),
        dk_fd: fd(
            switch_of(Params {
                kx: p.kx - hk,
                ..*p
            }),
            switch_of(Params {
                kx: p.kx + hk,
                ..*p
            }),
            hk,
        ),
        du_ift: analysis::db_du_at_fold(&fold),
        dk_ift: analysis::db_dkx_at_fold(p, &fold),
    })
}

/// `analyze sensitivity --json`'s value: db*/du and db*/dK_x at the switching fold, two
/// ways; an error if there is no switching fold at `p`.
pub fn sensitivity_json(p: &Params) -> Result<serde_json::Value> {
    Ok(sensitivity_value(p, &sensitivity_of(p)?))
}

fn sensitivity_value(p: &Params, s: &Sensitivity) -> serde_json::Value {
    json!({
        "params": params_json(p),
        "switch_fold": {"z": s.fold.z, "b": s.fold.b},
        "db_du": {"finite_difference": s.du_fd, "implicit_function": s.du_ift},
        "db_dkx": {"finite_difference": s.dk_fd, "implicit_function": s.dk_ift},
    })
}

fn sensitivity(a: &Model) -> Result<()> {
    let p = a.params()?;
    let s = sensitivity_of(&p)?;
    let value = sensitivity_value(&p, &s);
    let Sensitivity {
        fold,
        du_fd,
        dk_fd,
        du_ift,
        dk_ift,
    } = s;
    if let Some(dir) = &a.out {
        // Fig. 4 style: the implicit-function db*/dK_x evaluated along z.
        let zmax = 1.0f64.max(2.0 * fold.z.abs());
        let curve: Vec<(f64, f64)> = (0..=2000)
            .map(|i| {
                let z = -zmax + 2.0 * zmax * f64::from(i) / 2000.0;
                let f = analysis::Fold { z, b: p.b_of_z(z) };
                (z, analysis::db_dkx_at_fold(&p, &f))
            })
            .collect();
        write_file(
            dir,
            "sensitivity.csv",
            &format!(
                "quantity,finite_difference,implicit_function\ndb_du,{},{du_ift}\ndb_dkx,{},{dk_ift}\n",
                du_fd.map_or(String::new(), |v| v.to_string()),
                dk_fd.map_or(String::new(), |v| v.to_string())
            ),
        )?;
        write_curve(
            dir,
            &CurveFiles {
                csv: "db_dkx.csv",
                columns: "z,db_dkx",
                plot: "db_dkx",
                title: format!("db*/dK_x along z, {}", describe(&p)),
                axes: ("z", "db*/dK_x"),
                label: "db*/dK_x",
            },
            curve,
            &[(fold.z, dk_ift)],
        )?;
    }
    if a.json {
        println!("{value}");
        return Ok(());
    }
    println!(
        "switching fold z* = {:.9}, b* = {:.9} ({})",
        fold.z,
        fold.b,
        describe(&p)
    );
    let show = |v: Option<f64>| v.map_or("n/a".to_owned(), |x| format!("{x:.9}"));
    println!(
        "{:<8} {:>18} {:>18}",
        "", "finite difference", "implicit function"
    );
    println!("{:<8} {:>18} {:>18.9}", "db*/du", show(du_fd), du_ift);
    println!("{:<8} {:>18} {:>18.9}", "db*/dKx", show(dk_fd), dk_ift);
    Ok(())
}

/// The diagram's parameters checked (with the binary's messages, named by its flags) and
/// every equilibrium at each of its points: `(value of the parameter, equilibrium)`.
fn diagram_rows(a: &Diagram) -> Result<(Params, Vec<(f64, analysis::Equilibrium)>)> {
    let p = a.model.params()?;
    if !(a.from.is_finite() && a.to.is_finite() && a.from < a.to) {
        return Err(UsageError(format!(
            "--from {} --to {}: need finite numbers with from < to",
            a.from, a.to
        ))
        .into());
    }
    if !(2..=100_000).contains(&a.steps) {
        return Err(UsageError(format!("--steps {}: must be 2 to 100000", a.steps)).into());
    }
    if a.param != DiagramParam::B && a.from <= 0.0 {
        return Err(UsageError(format!("--from {}: u and kx must stay > 0", a.from)).into());
    }
    let mut rows = Vec::new();
    for i in 0..a.steps {
        let v = a.from + (a.to - a.from) * i as f64 / (a.steps - 1) as f64;
        let (q, b) = match a.param {
            DiagramParam::U => (Params { u: v, ..p }, a.model.b),
            DiagramParam::Kx => (Params { kx: v, ..p }, a.model.b),
            DiagramParam::B => (p, v),
        };
        for e in analysis::equilibria_at(&q, b) {
            rows.push((v, e));
        }
    }
    Ok((p, rows))
}

impl DiagramParam {
    /// The name `--param` takes.
    pub fn name(self) -> &'static str {
        match self {
            DiagramParam::U => "u",
            DiagramParam::B => "b",
            DiagramParam::Kx => "kx",
        }
    }
}

/// `analyze diagram --json`'s value for `p` and its `rows`.
fn diagram_value(
    p: &Params,
    param: DiagramParam,
    rows: &[(f64, analysis::Equilibrium)],
) -> serde_json::Value {
    json!({
        "params": params_json(p),
        "param": param.name(),
        "points": rows.iter().map(|(v, e)| json!({"param": v, "z": e.z, "x": e.x, "stable": e.stable})).collect::<Vec<_>>(),
    })
}

/// `analyze diagram --json`'s value: every equilibrium at each point of the diagram, with
/// its stability; the parameters checked as the binary checks its flags.
pub fn diagram_json(a: &Diagram) -> Result<serde_json::Value> {
    let (p, rows) = diagram_rows(a)?;
    Ok(diagram_value(&p, a.param, &rows))
}

fn diagram(a: &Diagram) -> Result<()> {
    let (p, rows) = diagram_rows(a)?;
    let name = a.param.name();
    let mut csv = format!("{name},z,x,stable,eig1_re,eig2_re\n");
    for (v, e) in &rows {
        csv.push_str(&format!(
            "{v},{},{},{},{},{}\n",
            e.z, e.x, e.stable, e.eig_re[0], e.eig_re[1]
        ));
    }
    if let Some(dir) = &a.model.out {
        write_file(dir, &format!("diagram-{name}.csv"), &csv)?;
        crate::plots::diagram(dir, name, &rows, p.d, a.param == DiagramParam::U)?;
    }
    if a.model.json {
        println!("{}", diagram_value(&p, a.param, &rows));
    } else {
        let stable = rows.iter().filter(|r| r.1.stable).count();
        println!(
            "{} equilibria over {name} in [{}, {}] ({stable} stable){}",
            rows.len(),
            a.from,
            a.to,
            a.model
                .out
                .as_ref()
                .map_or(String::new(), |d| format!("; wrote {}", d.display()))
        );
    }
    Ok(())
}
