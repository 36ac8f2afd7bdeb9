//! The coupled opinion/physical dynamics of `docs/model.md` as plain functions. Nothing here
//! knows about ticks, waypoints or the bus.
//!
//! Lengths are in units of l, the distance from x = 0 to a patch's outer edge, as in the
//! paper (where l = 1): x, x_bar and dx/dt are dimensionless multiples of l, so that
//! z - x and x - z compare like with like. The caller converts: a position of x metres is
//! x / l here, and an x_bar or dx/dt from here is multiplied by l to give metres.

/// S(z) = tanh(z): the odd saturating function of the NOD.
pub fn saturation(z: f64) -> f64 {
    z.tanh()
}

/// eta(z) = exp(-z^2 / (2 sigma^2)): the smooth switch between waypoint navigation
/// (|z| large, eta ~ 0) and task switching (|z| small, eta ~ 1).
pub fn eta(z: f64, sigma: f64) -> f64 {
    (-(z * z) / (2.0 * sigma * sigma)).exp()
}

/// x_bar(z) = (rho / l) tanh(k z): the x-coordinate of the waypoint, in units of l
/// (rho tanh(k z) metres).
pub fn waypoint_x(z: f64, rho_over_l: f64, k: f64) -> f64 {
    rho_over_l * (k * z).tanh()
}

/// The parameters of the coupled (z, x) system of eq. 3 for one agent at one instant.
/// `b` and `u` change during a run; the rest are the robot's constants.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Coupled {
    pub d: f64,
    pub u: f64,
    pub b: f64,
    pub kz: f64,
    pub kx: f64,
    pub k: f64,
    pub sigma: f64,
    /// rho / l of the current waypoint.
    pub rho_over_l: f64,
}

impl Coupled {
    /// f~(z) = -d z + u S(z) + b.
    pub fn f_uncoupled(&self, z: f64) -> f64 {
        -self.d * z + self.u * saturation(z) + self.b
    }

    /// dz/dt = f(z, x) = f~(z) - K_z eta(z) (z - x), with x in units of l.
    pub fn f(&self, z: f64, x: f64) -> f64 {
        self.f_uncoupled(z) - self.kz * eta(z, self.sigma) * (z - x)
    }

    /// dx/dt = h(z, x) = (1 - eta(z)) K_x (x_bar(z) - x) - eta(z) (x - z), with x and
    /// dx/dt in units of l (and of l per second).
    pub fn h(&self, z: f64, x: f64) -> f64 {
        let e = eta(z, self.sigma);
        let x_bar = waypoint_x(z, self.rho_over_l, self.k);
        (1.0 - e) * self.kx * (x_bar - x) - e * (x - z)
    }

    /// One classical RK4 step of the full 2-D system (z, x) over `dt`, with b and u fixed:
    /// the model on its own, as the analysis integrates it (an agent on the bus never
    /// integrates x: the world measures it).
    pub fn rk4_step(&self, z: f64, x: f64, dt: f64) -> (f64, f64) {
        let k1 = (self.f(z, x), self.h(z, x));
        let (z2, x2) = (z + 0.5 * dt * k1.0, x + 0.5 * dt * k1.1);
        let k2 = (self.f(z2, x2), self.h(z2, x2));
        let (z3, x3) = (z + 0.5 * dt * k2.0, x + 0.5 * dt * k2.1);
        let k3 = (self.f(z3, x3), self.h(z3, x3));
        let (z4, x4) = (z + dt * k3.0, x + dt * k3.1);
        let k4 = (self.f(z4, x4), self.h(z4, x4));
        (
            z + dt / 6.0 * (k1.0 + 2.0 * k2.0 + 2.0 * k3.0 + k4.0),
            x + dt / 6.0 * (k1.1 + 2.0 * k2.1 + 2.0 * k3.1 + k4.1),
        )
    }

    /// Integrates dz/dt = f(z, x) over `dt_s` with x held at the measured position (the
    /// robot's position is sampled once per tick), by `substeps` classical RK4 steps.
    pub fn integrate_z(&self, z: f64, x: f64, dt_s: f64, substeps: u32) -> f64 {
        debug_assert!(dt_s > 0.0 && substeps > 0);
        let h = dt_s / f64::from(substeps);
        let mut z = z;
        for _ in 0..substeps {
            let k1 = self.f(z, x);
            let k2 = self.f(z + 0.5 * h * k1, x);
            let k3 = self.f(z + 0.5 * h * k2, x);
            let k4 = self.f(z + h * k3, x);
            z += h / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4);
        }
        z
    }
}

/// The bias b(q) = s (tanh(q) - tanh(q_min)) of Section IV.
pub fn bias(q: f64, s: f64, q_min: f64) -> f64 {
    bias_from_tanh(q, s, q_min.tanh())
}

/// The bias b(q) = s (tanh(q) - tanh_q_min), with tanh(q_min) computed by the caller
/// once for many steps: the same value as `bias`, bit for bit.
pub fn bias_from_tanh(q: f64, s: f64, tanh_q_min: f64) -> f64 {
    s * (q.tanh() - tanh_q_min)
}

/// The efficiency q = (pieces collected in the patch + q0) / (distance travelled in the
/// patch + eps), with the distance in units of l.
pub fn efficiency(collected: u64, distance: f64, q0: f64, eps: f64) -> f64 {
    (collected as f64 + q0) / (distance + eps)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn paper() -> Coupled {
        Coupled {
            d: 1.0,
            u: 1.3,
            b: 0.0,
            kz: 2.0,
            kx: 3.0,
            k: 10.0,
            sigma: 0.1,
            rho_over_l: 0.5,
        }
    }

    /// `actual` within a relative `tol` of `expected`.
    fn close(actual: f64, expected: f64, tol: f64) -> bool {
        (actual - expected).abs() <= tol * expected.abs()
    }

    #[test]
    fn the_neutral_state_is_an_equilibrium_of_both_equations_that_each_term_leaves_with_its_sign() {
        // At b = 0, (z, x) = (0, 0) is at rest in both equations.
        let m = paper();
        assert_eq!(m.f(0.0, 0.0), 0.0);
        assert_eq!(m.h(0.0, 0.0), 0.0);
        // Every term vanishes there, so a sign error would keep it an equilibrium: what
        // shows eq. 3 is each term's push away from it. A bias b alone moves z at rate b.
        let biased = Coupled { b: 0.1, ..m };
        assert_eq!((biased.f(0.0, 0.0), biased.h(0.0, 0.0)), (0.1, 0.0));
        // The robot off x = 0 (eta = 1): the coupling pulls z toward it, K_z eta (x - z),
        // and it toward z, -eta (x - z).
        let x = 0.01;
        assert!(
            close(m.f(0.0, x), m.kz * x, 1e-12),
            "f(0, x) = {}",
            m.f(0.0, x)
        );
        assert!(close(m.h(0.0, x), -x, 1e-12), "h(0, x) = {}", m.h(0.0, x));
        // z off 0 with the robot at x = 0: to first order dz/dt = (u - d - K_z) z (self-
        // reinforcement, damping, coupling) and dx/dt = z (the robot follows, 1 - eta being
        // of order z^2).
        let z = 1e-4;
        let f = m.f(z, 0.0);
        assert!(close(f, (m.u - m.d - m.kz) * z, 1e-5), "f(z, 0) = {f}");
        assert!(close(m.h(z, 0.0), z, 1e-5), "h(z, 0) = {}", m.h(z, 0.0));
    }

    #[test]
    fn the_neutral_state_is_stable_below_u_star_and_unstable_above() {
        // Jacobian at (0, 0) by central differences; u* = d.
        for (u, stable) in [(0.8, true), (1.2, false)] {
            let m = Coupled { u, ..paper() };
            let e = 1e-6;
            let j = [
                [
                    (m.f(e, 0.0) - m.f(-e, 0.0)) / (2.0 * e),
                    (m.f(0.0, e) - m.f(0.0, -e)) / (2.0 * e),
                ],
                [
                    (m.h(e, 0.0) - m.h(-e, 0.0)) / (2.0 * e),
                    (m.h(0.0, e) - m.h(0.0, -e)) / (2.0 * e),
                ],
            ];
            let tr = j[0][0] + j[1][1];
            let det = j[0][0] * j[1][1] - j[0][1] * j[1][0];
            assert_eq!(tr < 0.0 && det > 0.0, stable, "u = {u}: tr {tr}, det {det}");
        }
    }

    #[test]
    fn rk4_matches_the_closed_form_of_a_linear_case() {
        // Far from z = 0 eta vanishes; with u = 0 the flow is dz/dt = -d z + b, whose
        // solution is known exactly.
        let m = Coupled {
            u: 0.0,
            b: 0.5,
            ..paper()
        };
        let z0 = 5.0;
        let z1 = m.integrate_z(z0, 0.0, 0.1, 4);
        let exact = 0.5 + (z0 - 0.5) * (-0.1f64).exp();
        assert!((z1 - exact).abs() < 1e-8, "{z1} vs {exact}");
    }

    #[test]
    fn bias_changes_sign_at_q_min_and_follows_s() {
        assert!(bias(2.0, 1.0, 1.5) > 0.0);
        assert!(bias(1.0, 1.0, 1.5) < 0.0);
        assert!(bias(1.0, -1.0, 1.5) > 0.0);
        assert_eq!(bias(1.5, 1.0, 1.5), 0.0);
        assert_eq!(efficiency(3, 1.99, 1.0, 0.01), 2.0);
    }
}
