//! Bifurcation analysis of the coupled (z, x) model of one agent, built on `model`:
//! equilibria, their stability, fold (saddle-node) points with b as the parameter, the
//! pitchfork at u* = d, and threshold sensitivities. Pure functions, no I/O.
//!
//! Equilibria reduce to one scalar equation. Solving f = 0 for x gives
//! X(z) = z + (d z - u S(z) - b) / (K_z eta(z)); putting it into h = 0 and solving for b,
//! which enters linearly, gives the equilibrium curve explicitly as b = B(z):
//!
//! B(z) = d z - u S(z) - K_z K_x eta (1 - eta) (x_bar(z) - z) / ((1 - eta) K_x + eta).
//!
//! Folds with b as the parameter are the extrema of B.

use crate::model::{eta, saturation, waypoint_x, Coupled};

/// The parameters of the analysis: the model's, with the waypoint scale rho / l fixed.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Params {
    pub d: f64,
    pub u: f64,
    pub kx: f64,
    pub kz: f64,
    pub k: f64,
    pub sigma: f64,
    /// rho / l.
    pub rho: f64,
}

impl Params {
    /// The paper's values (d 1, k 10, sigma 0.1, K_z 2, l 1) with u 1.3, K_x 3, rho 0.5.
    pub fn paper() -> Self {
        Self {
            d: 1.0,
            u: 1.3,
            kx: 3.0,
            kz: 2.0,
            k: 10.0,
            sigma: 0.1,
            rho: 0.5,
        }
    }

    /// The coupled vector field at bias `b`.
    pub fn field(&self, b: f64) -> Coupled {
        Coupled {
            d: self.d,
            u: self.u,
            b,
            kz: self.kz,
            kx: self.kx,
            k: self.k,
            sigma: self.sigma,
            rho_over_l: self.rho,
        }
    }

    fn coupling_term(&self, z: f64) -> f64 {
        let e = eta(z, self.sigma);
        let xb = waypoint_x(z, self.rho, self.k);
        self.kz * self.kx * e * (1.0 - e) * (xb - z) / ((1.0 - e) * self.kx + e)
    }

    /// b = B(z): the bias at which z is an equilibrium opinion.
    pub fn b_of_z(&self, z: f64) -> f64 {
        self.d * z - self.u * saturation(z) - self.coupling_term(z)
    }

    /// dB/dz, by a fourth-order central difference (B is smooth and cheap).
    pub fn db_dz(&self, z: f64) -> f64 {
        let h = 1e-4 * (1.0 + z.abs());
        (-self.b_of_z(z + 2.0 * h) + 8.0 * self.b_of_z(z + h) - 8.0 * self.b_of_z(z - h)
            + self.b_of_z(z - 2.0 * h))
            / (12.0 * h)
    }

    /// x at the equilibrium with opinion z and bias b: X(z) = z + (d z - u S(z) - b)/(K_z eta).
    /// On the curve b = B(z) this equals z + coupling/(K_z eta) and stays finite.
    pub fn x_of_z(&self, z: f64) -> f64 {
        let e = eta(z, self.sigma);
        let xb = waypoint_x(z, self.rho, self.k);
        // From h = 0: (1 - e) K_x (xb - x) = e (x - z)  =>  x = ((1-e) K_x xb + e z)/((1-e) K_x + e).
        ((1.0 - e) * self.kx * xb + e * z) / ((1.0 - e) * self.kx + e)
    }

    /// The Jacobian of (f, h) at (z, x) with bias b, by central differences.
    pub fn jacobian(&self, z: f64, x: f64, b: f64) -> [[f64; 2]; 2] {
        let m = self.field(b);
        let e = 1e-6;
        [
            [
                (m.f(z + e, x) - m.f(z - e, x)) / (2.0 * e),
                (m.f(z, x + e) - m.f(z, x - e)) / (2.0 * e),
            ],
            [
                (m.h(z + e, x) - m.h(z - e, x)) / (2.0 * e),
                (m.h(z, x + e) - m.h(z, x - e)) / (2.0 * e),
            ],
        ]
    }

    /// The equilibrium of opinion z on the curve, with its stability.
    pub fn equilibrium(&self, z: f64) -> Equilibrium {
        let b = self.b_of_z(z);
        let x = self.x_of_z(z);
        let j = self.jacobian(z, x, b);
        let eig = eigenvalues(j);
        Equilibrium {
            z,
            x,
            b,
            eig_re: [eig[0].0, eig[1].0],
            stable: eig[0].0 < 0.0 && eig[1].0 < 0.0,
        }
    }

    /// g(z) = h(z, X(z)) at bias b: the scalar equilibrium equation, zero on the curve.
    /// X divides by eta(z): accurate only for |z| within a few sigma.
    pub fn g(&self, z: f64, b: f64) -> f64 {
        let m = self.field(b);
        let big_x = z + (self.d * z - self.u * saturation(z) - b) / (self.kz * eta(z, self.sigma));
        m.h(z, big_x)
    }
}

/// One equilibrium of the 2-D system.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Equilibrium {
    pub z: f64,
    pub x: f64,
    pub b: f64,
    /// Real parts of the two eigenvalues of the Jacobian.
    pub eig_re: [f64; 2],
    pub stable: bool,
}

/// Eigenvalues (re, im) of a 2x2 matrix.
pub fn eigenvalues(j: [[f64; 2]; 2]) -> [(f64, f64); 2] {
    let tr = j[0][0] + j[1][1];
    let det = j[0][0] * j[1][1] - j[0][1] * j[1][0];
    let disc = tr * tr / 4.0 - det;
    if disc >= 0.0 {
        let s = disc.sqrt();
        [(tr / 2.0 - s, 0.0), (tr / 2.0 + s, 0.0)]
    } else {
        let s = (-disc).sqrt();
        [(tr / 2.0, -s), (tr / 2.0, s)]
    }
}

/// A fold (saddle-node) point of the equilibrium curve with b as the parameter.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Fold {
    pub z: f64,
    pub b: f64,
}

/// Brent-free bisection on a sign change of `f` in [lo, hi]; returns the root to ~1e-14.
fn bisect(f: impl Fn(f64) -> f64, mut lo: f64, mut hi: f64) -> f64 {
    let mut flo = f(lo);
    for _ in 0..200 {
        let mid = 0.5 * (lo + hi);
        let fm = f(mid);
        if fm == 0.0 {
            return mid;
        }
        if (fm < 0.0) == (flo < 0.0) {
            lo = mid;
            flo = fm;
        } else {
            hi = mid;
        }
        if (hi - lo).abs() < 1e-15 * (1.0 + mid.abs()) {
            break;
        }
    }
    0.5 * (lo + hi)
}

/// The range of z searched for equilibria: beyond it, |B| grows like (d - 0) |z| and no
/// fold can exist (eta and the waypoint term vanish, and d z - u tanh z is monotone).
pub fn z_range(p: &Params) -> f64 {
    // Outside |z| > u/d + 10 sigma + 1, B' = d - u sech^2 - (tiny) > 0.
    p.u / p.d + 10.0 * p.sigma + 1.0
}

/// All folds of B (zeros of B' where B' changes sign), in increasing z. The curve is
/// scanned on a grid fine against sigma and 1/k, then each sign change is bisected.
pub fn folds(p: &Params) -> Vec<Fold> {
    let zmax = z_range(p);
    let step = (p.sigma.min(1.0 / p.k) / 200.0).min(1e-3);
    let n = (2.0 * zmax / step).ceil() as usize;
    let mut out = Vec::new();
    let mut z0 = -zmax;
    let mut d0 = p.db_dz(z0);
    for i in 1..=n {
        let z1 = -zmax + 2.0 * zmax * i as f64 / n as f64;
        let d1 = p.db_dz(z1);
        if d0 != 0.0 && d1 != 0.0 && (d0 < 0.0) != (d1 < 0.0) {
            let z = bisect(|z| p.db_dz(z), z0, z1);
            out.push(Fold { z, b: p.b_of_z(z) });
        }
        z0 = z1;
        d0 = d1;
    }
    out
}

/// All equilibria at bias `b` (roots of B(z) = b), in increasing z, with stability.
pub fn equilibria_at(p: &Params, b: f64) -> Vec<Equilibrium> {
    let zmax = z_range(p) + b.abs() / p.d;
    let step = (p.sigma.min(1.0 / p.k) / 200.0).min(1e-3);
    let n = (2.0 * zmax / step).ceil() as usize;
    let r = |z: f64| p.b_of_z(z) - b;
    let mut out = Vec::new();
    let mut z0 = -zmax;
    let mut r0 = r(z0);
    for i in 1..=n {
        let z1 = -zmax + 2.0 * zmax * i as f64 / n as f64;
        let r1 = r(z1);
        if r1 == 0.0 {
            out.push(p.equilibrium(z1));
        } else if r0 != 0.0 && (r0 < 0.0) != (r1 < 0.0) {
            out.push(p.equilibrium(bisect(r, z0, z1)));
        }
        z0 = z1;
        r0 = r1;
    }
    out
}

/// The stable equilibrium reached from (z, x) under bias b: integrates the 2-D ODE until
/// it settles (RK4, dt 0.01, at most `t_max`).
pub fn settle(p: &Params, b: f64, mut z: f64, mut x: f64, t_max: f64) -> (f64, f64) {
    let m = p.field(b);
    let dt = 0.01;
    let steps = (t_max / dt) as usize;
    for _ in 0..steps {
        let (z1, x1) = m.rk4_step(z, x, dt);
        let settled = (z1 - z).abs() < 1e-12 && (x1 - x).abs() < 1e-12;
        (z, x) = (z1, x1);
        if settled {
            break;
        }
    }
    (z, x)
}

/// Integrates the 2-D model from (z, x) while b(t) = b0 + rate t, until z changes sign
/// (returns that time and b) or `t_max`. RK4 with b frozen over each step of `dt`.
pub fn ramp_until_sign_change(
    p: &Params,
    (mut z, mut x): (f64, f64),
    b0: f64,
    rate: f64,
    dt: f64,
    t_max: f64,
) -> Option<(f64, f64)> {
    let sign = z.signum();
    let mut t = 0.0;
    while t < t_max {
        let b = b0 + rate * t;
        let (z1, x1) = p.field(b).rk4_step(z, x, dt);
        if z1 * sign < 0.0 {
            return Some((t, b));
        }
        (z, x) = (z1, x1);
        t += dt;
    }
    None
}

/// The switching thresholds: following the stable branch an agent sits on, as b changes
/// slowly, through every fold it meets, until the agent lands with the other sign.
#[derive(Debug, Clone, PartialEq)]
pub struct Thresholds {
    pub folds: Vec<Fold>,
    /// b at which an agent committed to z > 0 at b = 0 ends with z < 0 as b decreases.
    pub switch_down_b: Option<f64>,
    /// The mirror: b at which an agent committed to z < 0 ends with z > 0 as b increases.
    pub switch_up_b: Option<f64>,
}

/// Follows the committed branch of sign `sign` (+1 or -1) from b = 0 in the direction that
/// opposes it, fold by fold, deciding after each fold where the agent lands by integrating
/// the 2-D ODE. Returns the b of the fold after which the opinion has the other sign.
fn switch_b(p: &Params, folds: &[Fold], sign: f64) -> Option<f64> {
    // The committed equilibrium at b = 0: the stable one of the right sign farthest out.
    let start = equilibria_at(p, 0.0)
        .into_iter()
        .filter(|e| e.stable && e.z * sign > 0.0)
        .max_by(|a, b| (a.z * sign).total_cmp(&(b.z * sign)))?;
    let mut z = start.z;
    let mut b_now = 0.0;
    // Going down in b (sign +1) the branch moves toward smaller z and ends at a local
    // minimum of B below b_now; mirrored for sign -1.
    for _ in 0..=folds.len() {
        let next = folds
            .iter()
            .filter(|f| (f.z - z) * sign < 0.0 && (f.b - b_now) * sign < 0.0)
            .max_by(|a, c| (a.z * sign).total_cmp(&(c.z * sign)))?;
        // Just past the fold the branch is gone: see where the agent goes. Start a little
        // beyond the fold in z, so the slow passage past the fold's ghost (whose duration
        // grows like 1/sqrt of the distance in b) does not stall the integration.
        let b_past = next.b - sign * 1e-7 * (1.0 + next.b.abs());
        let z0 = next.z - sign * 0.05 * p.sigma.min(1.0 / p.k);
        let (z_end, _) = settle(p, b_past, z0, p.x_of_z(next.z), 1e5);
        if z_end * sign < 0.0 {
            return Some(next.b);
        }
        z = z_end;
        b_now = b_past;
    }
    None
}

pub fn thresholds(p: &Params) -> Thresholds {
    let folds = folds(p);
    Thresholds {
        switch_down_b: switch_b(p, &folds, 1.0),
        switch_up_b: switch_b(p, &folds, -1.0),
        folds,
    }
}

/// Type of the pitchfork at (z, u, b) = (0, d, 0).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PitchforkKind {
    Supercritical,
    Subcritical,
    Degenerate,
}

/// The pitchfork at u* = d: g_zzz(0) computed numerically from g, and the closed form
/// -2d/K_z - 3 K_x (1 - k rho)/sigma^2 (`docs/model.md`) for comparison.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pitchfork {
    pub u_star: f64,
    pub cubic: f64,
    pub cubic_closed_form: f64,
    /// The paper's printed formula (sigma, not sigma^2, in the second denominator).
    pub cubic_paper_printed: f64,
    pub kind: PitchforkKind,
}

pub fn pitchfork(p: &Params) -> Pitchfork {
    let at = Params { u: p.d, ..*p };
    // Third derivative of g at 0 by a 4th-order central stencil; g is odd, so the
    // Richardson pair of steps h and h/2 removes the h^2 error.
    let g = |z: f64| at.g(z, 0.0);
    let d3 = |h: f64| (g(2.0 * h) - 2.0 * g(h) + 2.0 * g(-h) - g(-2.0 * h)) / (2.0 * h * h * h);
    let h = 0.02 * p.sigma.min(1.0 / p.k);
    let cubic = (4.0 * d3(h / 2.0) - d3(h)) / 3.0;
    let cubic_closed_form =
        -2.0 * p.d / p.kz - 3.0 * p.kx * (1.0 - p.k * p.rho) / (p.sigma * p.sigma);
    let cubic_paper_printed = -2.0 * p.d / p.kz - 3.0 * p.kx * (1.0 - p.k * p.rho) / p.sigma;
    let scale = 2.0 * p.d / p.kz + 3.0 * p.kx * (1.0 + p.k * p.rho) / (p.sigma * p.sigma);
    let kind = if cubic.abs() < 1e-4 * scale {
        PitchforkKind::Degenerate
    } else if cubic < 0.0 {
        PitchforkKind::Supercritical
    } else {
        PitchforkKind::Subcritical
    };
    Pitchfork {
        u_star: p.d,
        cubic,
        cubic_closed_form,
        cubic_paper_printed,
        kind,
    }
}

/// db*/du at a fold: -S(z*) (the paper's theorem), since b enters B linearly and
/// dB/dz = 0 there.
pub fn db_du_at_fold(fold: &Fold) -> f64 {
    -saturation(fold.z)
}

/// db*/dK_x at a fold by the implicit-function formula: -(partial of the coupling term
/// in B with respect to K_x) at z*.
pub fn db_dkx_at_fold(p: &Params, fold: &Fold) -> f64 {
    let z = fold.z;
    let e = eta(z, p.sigma);
    let xb = waypoint_x(z, p.rho, p.k);
    let den = (1.0 - e) * p.kx + e;
    -p.kz * e * e * (1.0 - e) * (xb - z) / (den * den)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_curve_passes_through_every_equilibrium_of_the_vector_field() {
        let p = Params::paper();
        for z in [-1.3, -0.4, -0.05, 0.02, 0.3, 0.9, 2.0] {
            let e = p.equilibrium(z);
            let m = p.field(e.b);
            assert!(
                m.f(e.z, e.x).abs() < 1e-12,
                "f = {} at z = {z}",
                m.f(e.z, e.x)
            );
            assert!(
                m.h(e.z, e.x).abs() < 1e-12,
                "h = {} at z = {z}",
                m.h(e.z, e.x)
            );
            // g divides by eta: usable only where eta is not tiny (the pitchfork's
            // neighbourhood), which is where it is used.
            if z.abs() < 3.0 * p.sigma {
                assert!(p.g(z, e.b).abs() < 1e-9, "g = {} at z = {z}", p.g(z, e.b));
            }
        }
    }

    #[test]
    fn the_jacobian_at_the_origin_matches_its_closed_form() {
        // J(0, 0) = [[u - d - K_z, K_z], [1, -1]]: det = d - u, so (0, 0) loses stability
        // at u* = d.
        for u in [0.7, 1.0, 1.3] {
            let p = Params {
                u,
                ..Params::paper()
            };
            let j = p.jacobian(0.0, 0.0, 0.0);
            let expected = [[u - p.d - p.kz, p.kz], [1.0, -1.0]];
            for r in 0..2 {
                for c in 0..2 {
                    assert!((j[r][c] - expected[r][c]).abs() < 1e-6, "J{r}{c} at u {u}");
                }
            }
        }
    }

    #[test]
    fn the_model_is_symmetric_under_z_x_b_to_minus() {
        let p = Params::paper();
        for (z, x, b) in [(0.3, 0.2, 0.1), (-1.1, 0.7, -0.2), (0.05, -0.4, 0.02)] {
            let m = p.field(b);
            let mm = p.field(-b);
            assert!((m.f(z, x) + mm.f(-z, -x)).abs() < 1e-14);
            assert!((m.h(z, x) + mm.h(-z, -x)).abs() < 1e-14);
        }
        let folds = folds(&p);
        for f in &folds {
            assert!(
                folds
                    .iter()
                    .any(|g| (g.z + f.z).abs() < 1e-7 && (g.b + f.b).abs() < 1e-9),
                "fold {f:?} has no mirror"
            );
        }
    }

    #[test]
    fn thresholds_move_as_minus_s_of_z_star_with_u() {
        for u in [1.1, 1.3, 1.6] {
            let p = Params {
                u,
                ..Params::paper()
            };
            let du = 1e-5;
            let up = folds(&Params { u: u + du, ..p });
            let down = folds(&Params { u: u - du, ..p });
            for f in folds(&p) {
                let near = |v: &[Fold]| {
                    v.iter()
                        .min_by(|a, b| (a.z - f.z).abs().total_cmp(&(b.z - f.z).abs()))
                        .map(|g| g.b)
                        .expect("fold persists")
                };
                let fd = (near(&up) - near(&down)) / (2.0 * du);
                assert!(
                    (fd - db_du_at_fold(&f)).abs() < 1e-5,
                    "u {u}, fold at z {}: finite difference {fd} vs -S(z*) {}",
                    f.z,
                    db_du_at_fold(&f)
                );
            }
        }
    }

    /// b at which z changes sign while b ramps slowly from 0 at `rate` per unit time
    /// (negative: down) in a simulation of the 2-D ODE started on the committed branch.
    fn sweep_switch_b(p: &Params, rate: f64) -> Option<f64> {
        let sign = -rate.signum();
        let start = equilibria_at(p, 0.0)
            .into_iter()
            .filter(|e| e.stable && e.z * sign > 0.0)
            .max_by(|a, b| (a.z * sign).total_cmp(&(b.z * sign)))?;
        ramp_until_sign_change(p, (start.z, start.x), 0.0, rate, 0.01, 0.6 / rate.abs())
            .map(|(_, b)| b)
    }

    #[test]
    fn fold_thresholds_agree_with_slow_sweeps_of_b() {
        // Tolerance 0.005 in b at a ramp of 2e-5 per unit time: the sweep lags the fold by
        // the slow passage near it (~ rate^(2/3)) plus the jump time times the rate, and the
        // jump is slow for slow robots (small K_x).
        let sets = [
            ("paper, 3 folds per side", Params::paper()),
            (
                "u 1.1",
                Params {
                    u: 1.1,
                    ..Params::paper()
                },
            ),
            (
                "u 1.6",
                Params {
                    u: 1.6,
                    ..Params::paper()
                },
            ),
            (
                "robot K_x 0.11",
                Params {
                    kx: 0.11,
                    ..Params::paper()
                },
            ),
            (
                "Fig. 4 (u 1.2, K_x 0.05, rho 0.8)",
                Params {
                    u: 1.2,
                    kx: 0.05,
                    rho: 0.8,
                    ..Params::paper()
                },
            ),
            (
                "weak coupling K_z 0.2",
                Params {
                    kz: 0.2,
                    ..Params::paper()
                },
            ),
        ];
        let mut multi = 0;
        for (name, p) in sets {
            let t = thresholds(&p);
            if t.folds.iter().filter(|f| f.z > 0.0).count() > 1 {
                multi += 1;
            }
            let down = t
                .switch_down_b
                .unwrap_or_else(|| panic!("{name}: no switch down"));
            let up = t
                .switch_up_b
                .unwrap_or_else(|| panic!("{name}: no switch up"));
            assert!((down + up).abs() < 1e-9, "{name}: thresholds not symmetric");
            let swept =
                sweep_switch_b(&p, -2e-5).unwrap_or_else(|| panic!("{name}: sweep never switched"));
            eprintln!(
                "{name}: folds {:?}, switch_down_b {down:.6}, sweep {swept:.6}",
                t.folds.iter().map(|f| (f.z, f.b)).collect::<Vec<_>>()
            );
            assert!(
                swept <= down + 1e-9,
                "{name}: sweep switched at {swept} before the fold {down}"
            );
            assert!(
                (swept - down).abs() < 0.005,
                "{name}: sweep {swept} vs fold {down}"
            );
            let swept_up = sweep_switch_b(&p, 2e-5).expect("sweep up switches");
            assert!(
                (swept_up - up).abs() < 0.005,
                "{name}: sweep up {swept_up} vs fold {up}"
            );
        }
        assert!(multi >= 1, "no parameter set had several folds per side");
    }

    /// Which side of u* small non-zero equilibria (at b = 0) exist on, found from B
    /// directly on a fine logarithmic grid of z: +1 above u* (supercritical), -1 below.
    fn branch_side(p: &Params) -> i32 {
        let small_roots = |u: f64| {
            let q = Params { u, ..*p };
            // From 1e-7 to 0.5 sigma, geometrically: the pitchfork's branches, not the
            // outer ones.
            let top = (0.5 * p.sigma / 1e-7).log10();
            let zs: Vec<f64> = (0..=4000)
                .map(|i| 1e-7 * 10f64.powf(top * i as f64 / 4000.0))
                .collect();
            zs.windows(2)
                .filter(|w| (q.b_of_z(w[0]) < 0.0) != (q.b_of_z(w[1]) < 0.0))
                .count()
        };
        let delta = 1e-4;
        match (small_roots(p.d + delta) > 0, small_roots(p.d - delta) > 0) {
            (true, false) => 1,
            (false, true) => -1,
            other => panic!("branches on both or neither side: {other:?} for {p:?}"),
        }
    }

    #[test]
    fn the_pitchfork_type_follows_the_numerical_cubic_on_both_sides_of_the_degenerate_surface() {
        let paper = Params::paper();
        // K_x at which -2d/K_z - 3 K_x (1 - k rho)/sigma^2 = 0 for the paper's other values.
        let kx_degenerate =
            paper.sigma.powi(2) * 2.0 * paper.d / (paper.kz * 3.0 * (paper.k * paper.rho - 1.0));
        let cases = [
            (paper, PitchforkKind::Subcritical, false),
            (
                Params { rho: 0.05, ..paper },
                PitchforkKind::Supercritical,
                false,
            ),
            // The paper's printed form (sigma, not sigma^2) says supercritical here.
            (
                Params {
                    kx: 3.0 * kx_degenerate,
                    ..paper
                },
                PitchforkKind::Subcritical,
                true,
            ),
            (
                Params {
                    kx: 6.0 * kx_degenerate,
                    ..paper
                },
                PitchforkKind::Subcritical,
                true,
            ),
            (
                Params {
                    kx: 0.3 * kx_degenerate,
                    ..paper
                },
                PitchforkKind::Supercritical,
                false,
            ),
        ];
        for (p, kind, printed_wrong) in cases {
            let pf = pitchfork(&p);
            assert_eq!(pf.kind, kind, "{p:?}: cubic {}", pf.cubic);
            let rel = (pf.cubic - pf.cubic_closed_form).abs() / pf.cubic_closed_form.abs().max(1.0);
            assert!(
                rel < 1e-5,
                "{p:?}: numerical {} vs closed form {}",
                pf.cubic,
                pf.cubic_closed_form
            );
            assert_eq!(
                (pf.cubic_paper_printed < 0.0) != (pf.cubic < 0.0),
                printed_wrong,
                "{p:?}: printed {} vs {}",
                pf.cubic_paper_printed,
                pf.cubic
            );
            let side = branch_side(&p);
            let expected = if kind == PitchforkKind::Supercritical {
                1
            } else {
                -1
            };
            assert_eq!(
                side, expected,
                "{p:?}: branches on the wrong side for {kind:?}"
            );
        }
        let degenerate = pitchfork(&Params {
            kx: kx_degenerate,
            ..paper
        });
        assert_eq!(
            degenerate.kind,
            PitchforkKind::Degenerate,
            "cubic {}",
            degenerate.cubic
        );
    }

    #[test]
    fn db_dkx_by_the_implicit_function_formula_matches_finite_differences() {
        for p in [
            Params::paper(),
            Params {
                kx: 0.11,
                rho: 0.75,
                ..Params::paper()
            },
            Params {
                u: 1.2,
                kx: 0.05,
                rho: 0.8,
                ..Params::paper()
            },
        ] {
            let h = 1e-6 * p.kx;
            let lo = folds(&Params { kx: p.kx - h, ..p });
            let hi = folds(&Params { kx: p.kx + h, ..p });
            for (i, f) in folds(&p).iter().enumerate() {
                let fd = (hi[i].b - lo[i].b) / (2.0 * h);
                let ift = db_dkx_at_fold(&p, f);
                assert!(
                    (fd - ift).abs() < 1e-6 * (1.0 + ift.abs()),
                    "{p:?} fold {i}: finite difference {fd} vs formula {ift}"
                );
            }
        }
    }

    /// Time at which z changes sign when b steps from b0 = 1 - tanh(q_min) (a fresh patch)
    /// to -0.3 (efficiency collapsed) at t = 0, with the robot's speed limited to
    /// `speed_max` (dx/dt clipped, as the world clips a command).
    fn switch_time_with_speed_limit(p: &Params, speed_max: f64) -> f64 {
        let b0 = 1.0 - 1.5f64.tanh();
        let start = equilibria_at(p, b0)
            .into_iter()
            .filter(|e| e.stable && e.z > 0.0)
            .max_by(|a, b| a.z.total_cmp(&b.z))
            .expect("committed branch");
        let (mut z, mut x) = (start.z, start.x);
        let dt = 0.001;
        let mut t = 0.0;
        while t < 500.0 {
            let m = p.field(-0.3);
            let dz = m.f(z, x);
            let dx = m.h(z, x).clamp(-speed_max, speed_max);
            z += dt * dz;
            x += dt * dx;
            if z < 0.0 {
                return t;
            }
            t += dt;
        }
        panic!("no switch within 500 s at speed limit {speed_max}");
    }

    #[test]
    fn a_robot_with_half_the_speed_limit_switches_later_under_the_same_bias() {
        // Twins: same parameters and the same b(t); only the speed limit differs. The slow
        // one's measured x lags, and K_z eta (z - x) holds its opinion back. Measured:
        // z changes sign at 10.04 s (0.2 m/s) and 10.46 s (0.1 m/s).
        let p = Params {
            kx: 0.11,
            rho: 0.75,
            ..Params::paper()
        };
        let fast = switch_time_with_speed_limit(&p, 0.2);
        let slow = switch_time_with_speed_limit(&p, 0.1);
        eprintln!("switch at {fast:.2} s (0.2 m/s) vs {slow:.2} s (0.1 m/s)");
        assert!(
            slow > fast + 0.1,
            "slow twin switched at {slow} s, fast at {fast} s"
        );
    }
}
