//! Flags of `nodswarm analyze ...`: what clap parses, nothing else. The model parameters
//! are checked in `config/lab.rs`; the commands run in the lab's `analyze.rs`.

use std::path::PathBuf;

use clap::{Args, Subcommand, ValueEnum};

#[derive(Subcommand, Debug)]
pub enum AnalyzeCommand {
    /// Fold (saddle-node) points of the equilibrium curve in b, and which is the switch.
    Thresholds(ModelArgs),
    /// The pitchfork at u* = d: its cubic coefficient and type.
    Pitchfork(ModelArgs),
    /// Branches of equilibria with stability over one parameter, as CSV and plots.
    Diagram(DiagramArgs),
    /// db*/du and db*/dK_x at the switching fold, two ways.
    Sensitivity(ModelArgs),
    /// Apply the world's collision-avoidance filter to one scene (JSON) and print the
    /// safe velocities.
    SafetyFilter(SafetyFilterArgs),
}

#[derive(Args, Debug, Clone)]
pub struct ModelArgs {
    /// Damping d.
    #[arg(long, default_value_t = 1.0)]
    pub d: f64,
    /// Attention u.
    #[arg(long, default_value_t = 1.3)]
    pub u: f64,
    /// Bias b (diagram over u or kx only).
    #[arg(long, default_value_t = 0.0, allow_negative_numbers = true)]
    pub b: f64,
    /// Physical gain K_x.
    #[arg(long, default_value_t = 3.0)]
    pub kx: f64,
    /// Coupling weight K_z.
    #[arg(long, default_value_t = 2.0)]
    pub kz: f64,
    /// Waypoint gain k.
    #[arg(long, default_value_t = 10.0)]
    pub k: f64,
    /// Switch width sigma.
    #[arg(long, default_value_t = 0.1)]
    pub sigma: f64,
    /// Waypoint scale rho / l.
    #[arg(long, default_value_t = 0.5)]
    pub rho: f64,
    /// Print one JSON object instead of a table.
    #[arg(long)]
    pub json: bool,
    /// Also write CSV (and plots) into this folder.
    #[arg(long, value_name = "DIR")]
    pub out: Option<PathBuf>,
}

#[derive(Args, Debug)]
pub struct SafetyFilterArgs {
    /// The scene: {"safety_radius_m", "barrier_gain", "robots": [{"p": [x, y],
    /// "v_cmd": [vx, vy], "speed_max_mps": s}], optional "arena": {"half_width_m",
    /// "half_height_m"}, "class_k": "cubic"|"linear", "sensing_radius_m"}.
    #[arg(long, value_name = "FILE")]
    pub scene: PathBuf,
    #[arg(long)]
    pub json: bool,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum DiagramParam {
    U,
    B,
    Kx,
}

#[derive(Args, Debug)]
pub struct DiagramArgs {
    #[command(flatten)]
    pub model: ModelArgs,
    /// The parameter on the horizontal axis.
    #[arg(long, value_enum)]
    pub param: DiagramParam,
    #[arg(long, value_name = "A", allow_negative_numbers = true)]
    pub from: f64,
    #[arg(long, value_name = "B", allow_negative_numbers = true)]
    pub to: f64,
    /// Grid points along the parameter.
    #[arg(long, default_value_t = 400)]
    pub steps: usize,
}
