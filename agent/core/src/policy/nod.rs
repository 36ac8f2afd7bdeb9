//! NOD, the paper's rule: the opinion z follows the coupled model (`crate::model`),
//! integrated over each tick with x held at the measured x, and the robot heads for the
//! waypoint x_bar(z) = rho tanh(k z) with the model's command. A change of sign of z is a
//! switch.

use nalgebra::Vector2;

use super::{Inputs, Rule};
use crate::common::Common;
use crate::model;

/// NOD keeps nothing of its own: its opinion is the agent's z.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub(crate) struct Nod;

impl Rule for Nod {
    /// l times the model's (rho / l) tanh(k z), that is rho tanh(k z), which lies between
    /// x = 0 and the draw rho in the patch that z favours.
    fn waypoint_x(&self, c: &Common) -> f64 {
        let l = c.l();
        l * model::waypoint_x(c.z, c.rho_m / l, c.params.k)
    }

    /// The model runs in units of l: x enters as x / l, dx/dt leaves times l. y is not
    /// coupled to z, and K_y (y_bar - y) is the same in any unit.
    fn velocity(
        &self,
        c: &Common,
        inputs: Inputs,
        position: Vector2<f64>,
        _waypoint: Vector2<f64>,
    ) -> Vector2<f64> {
        let l = c.l();
        Vector2::new(
            l * c.dynamics(inputs.b).h(c.z, position.x / l),
            c.params.ky * (c.y_bar_m - position.y),
        )
    }

    /// `substeps` RK4 steps of dt / `substeps` with x and b held, counting a change of
    /// sign as a switch.
    fn pass_tick(&mut self, c: &mut Common, inputs: Inputs, _t_s: f64, dt_s: f64) {
        let x = inputs.x_m / c.l();
        let z_next = c
            .dynamics(inputs.b)
            .integrate_z(c.z, x, dt_s, c.params.substeps);
        if z_next * c.z < 0.0 {
            c.opinion_switches += 1;
        }
        c.z = z_next;
    }
}

#[cfg(test)]
mod tests {
    use nodswarm_protocol::{JoinGrant, Observation, PatchGeometry, PatchId, Policy};
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    use crate::decision::testing::*;
    use crate::decision::{AgentCore, MAX_GAP_S};
    use crate::model;

    #[test]
    fn an_agent_with_no_trash_loses_efficiency_and_switches_patch() {
        let traj = closed_loop(0.05, 120.0, 0.2);
        let t = first_switch_s(&traj).expect("no switch in 120 s without any trash");
        assert!(t > 5.0, "switched at {t} s, before q could fall");
        // After the switch the robot really travels to patch 2 and works there.
        let after: Vec<_> = traj.iter().filter(|s| s.0 > t).collect();
        let in_patch_2 = after.iter().filter(|s| s.2 < -0.5).count();
        assert!(
            in_patch_2 > 100,
            "only {in_patch_2} ticks in patch 2 after the switch"
        );
    }

    #[test]
    fn halving_dt_changes_the_trajectory_by_less_than_the_stated_tolerance() {
        // Tolerance: 0.05 in z and 0.05 m in x at every common time of a 60 s run that
        // includes the first switch, and the switch time within 2 coarse ticks.
        // Measured: |dz| <= 0.020, |dx| <= 0.004 m, switch at 48.35 s vs 48.275 s.
        let coarse = closed_loop(0.05, 60.0, 0.2);
        let fine = closed_loop(0.025, 60.0, 0.2);
        let t_c = first_switch_s(&coarse).expect("coarse switches");
        let t_f = first_switch_s(&fine).expect("fine switches");
        assert!((t_c - t_f).abs() <= 0.1, "switch at {t_c} vs {t_f}");
        let mut worst = (0.0f64, 0.0f64);
        for (i, &(t, z, x)) in coarse.iter().enumerate() {
            let (tf, zf, xf) = fine[2 * i];
            assert!((t - tf).abs() < 1e-9);
            worst = (worst.0.max((z - zf).abs()), worst.1.max((x - xf).abs()));
        }
        eprintln!("dt 0.05 vs 0.025: switch at {t_c} s vs {t_f} s, worst |dz|, |dx| = {worst:?}");
        assert!(
            worst.0 < 0.05 && worst.1 < 0.05,
            "worst |dz|, |dx| = {worst:?}"
        );
    }

    #[test]
    fn a_robot_that_cannot_move_never_switches() {
        // The bias favours patch 2 from the first tick and stays there: no trash, and q0
        // and eps so large that q = (0 + q0) / (distance / l + eps) = 1.000001 however far
        // the robot travels, so b = tanh(1.000001) - tanh(3) = -0.234 at any speed.
        let mut g = grant(0.75);
        g.model.q_min = 3.0;
        g.model.q0 = 1.000001e9;
        g.model.eps = 1.0e9;
        // A robot that can move follows its opinion toward x = 0 and switches: the bias
        // alone is enough.
        let free = closed_loop_of(&g, 0.05, 120.0, 0.2);
        assert!(
            first_switch_s(&free).is_some(),
            "a free robot with b = -0.234 never switched"
        );
        // Speed limit zero: x stays at 0.75 in patch 1, and the coupling K_z eta (z - x)
        // holds z on the patch-1 side (at z = 0, dz/dt = b + K_z x = 1.27 > 0). This is the
        // paper's point: physical constraints enter the decision through x.
        let stuck = closed_loop_of(&g, 0.05, 120.0, 0.0);
        assert!(stuck.iter().all(|&(_, _, x)| x == 0.75));
        assert_eq!(first_switch_s(&stuck), None);
    }

    #[test]
    fn at_l_2_m_the_waypoint_lies_toward_the_patch_that_z_favours_for_every_z() {
        // Patches from 1 m to 2 m out: l = 2 m.
        let mut g = grant(1.5);
        g.patches = PatchGeometry {
            inner_x_m: 1.0,
            outer_x_m: 2.0,
            half_height_m: 1.0,
        };
        let (inner, outer) = (g.patches.inner_x_m, g.patches.outer_x_m);
        let mut agent = AgentCore::new(&g).expect("plausible grant");
        let k = agent.common.params.k;
        // z over [-4, 4] in steps of 0.001 (tanh(k z) covers (-1, 1) and saturates at
        // both ends), and far beyond.
        let zs: Vec<f64> = (-4000..=4000)
            .map(|i| f64::from(i) * 1e-3)
            .chain([-1e6, -50.0, 50.0, 1e6])
            .collect();
        for _ in 0..200 {
            agent.common.draw_waypoint();
            for &z in &zs {
                agent.common.z = z;
                let w = agent.waypoint();
                // Never past the outer edge, and on the side of z (x = 0 at z = 0).
                assert!(w.x.abs() <= outer, "z = {z}: waypoint x = {} m", w.x);
                assert!(
                    w.x * z > 0.0 || (z == 0.0 && w.x == 0.0),
                    "z = {z}: x = {}",
                    w.x
                );
                if z != 0.0 {
                    // On the line from x = 0 to a point of the patch: x_bar = rho tanh(k z)
                    // with rho in [inner, outer], so it slides inward only as |z| shrinks.
                    let rho = w.x / (k * z).tanh();
                    assert!(
                        rho >= inner * (1.0 - 1e-12) && rho <= outer * (1.0 + 1e-12),
                        "z = {z}: x_bar = {} m is {rho} m times tanh(k z)",
                        w.x
                    );
                }
                // Committed (|z| at least |z(0)| = 1, where tanh(k z) is 1 to 4e-9): the
                // waypoint is inside the favoured patch.
                if z.abs() >= 1.0 {
                    assert_eq!(
                        g.patches.patch_at(w),
                        PatchId::favoured_by(z),
                        "z = {z}: waypoint {w:?} outside the patch"
                    );
                }
            }
        }
    }

    #[test]
    fn an_agent_at_l_2_m_does_what_it_does_at_l_1_m_scaled() {
        // The model works in units of l, so in a world twice as large (patches, start,
        // arrival radius and speed limit) the same agent decides exactly the same: the
        // same opinion at every tick, at twice the position. Exactly, bit for bit: scaling
        // by a power of two commutes with floating-point rounding. The run includes the
        // loss of efficiency (distance in units of l) and the switch to patch 2; and, for
        // a robot limited to 0.8 mm/s, which comes 1 cm (1 % of l) closer to its waypoint
        // only every 12.5 s, the stall rule's redraws after stall_s = 10 s.
        let g = grant(0.75);
        for speed_max_mps in [0.2, 0.0008] {
            let small = closed_loop_of(&g, 0.05, 120.0, speed_max_mps);
            let large = closed_loop_of(&scaled(g.clone(), 2.0), 0.05, 120.0, 2.0 * speed_max_mps);
            if speed_max_mps == 0.2 {
                assert!(first_switch_s(&small).is_some(), "no switch to compare");
            }
            for (&(t, z, x), &(t2, z2, x2)) in small.iter().zip(&large) {
                assert_eq!(t, t2);
                assert_eq!(z, z2, "{speed_max_mps} m/s: z at {t} s");
                assert_eq!(2.0 * x, x2, "{speed_max_mps} m/s: x at {t} s");
            }
        }
    }

    #[test]
    fn a_robot_that_misses_every_other_observation_has_the_lossless_opinion_within_the_hold_error()
    {
        // The lossless robot over 60 s, through its first switch; a second agent gets the
        // same observations at even ticks only, every other one lost. The positions are
        // the lossless robot's, so what differs is the agent's handling of the gap alone.
        let g = grant(0.75);
        let lossless = observed_loop(&g, 60.0);
        let mut lossy = AgentCore::new(&g).expect("plausible grant");
        let m = g.model;
        let (dt, l) = (0.05, g.patches.outer_x_m);
        // The tolerance. Over a lost tick the lossy agent holds x and b of the tick before,
        // so its field f(z) = -d z + u tanh z + b - K_z eta(z) (z - x / l) differs from the
        // lossless agent's by at most delta_k = |b_held - b_k| + K_z eta(z) |x_held - x_k| / l
        // (u is the same; b also differs at a delivered tick by what the chords between
        // delivered positions miss of the path, counted the same way). Where |z| >= Z, the
        // flow's rate of spreading is at most
        //   df/dz = -d + u sech^2 z - K_z eta(z) (1 - z (z - x / l) / sigma^2) <= L(Z)
        //   L(Z) = -d + u sech^2 Z + K_z eta(Z) (1 + Z (Z + 2) / sigma^2)
        // (|x| / l <= 2; for Z > sigma both terms only fall as |z| grows), negative while
        // the robot is committed (-0.27 /s at Z = 0.8), positive as z nears 0. Over tick k
        // both opinions lie where |z| >= Z_k = min(|z_k|, |z_{k+1}|) - E (the lossless z
        // moves monotonically within a tick, a 1-D flow, and the lossy one is within E of
        // it), so (Groenwall over each tick)
        //   E_{k+1} = exp(L(Z_k) dt) E_k + dt delta_k,  E_0 = 0,
        // plus 1e-9 for RK4's error and rounding (RK4 at h = dt / 4 follows the flow's
        // spreading to 1e-11 per tick). Checked while Z_k >= 0.4 (past it, near the
        // switch, L grows to several per second and the bound says nothing).
        let spread = |z: f64| {
            -m.d + m.u / z.cosh().powi(2)
                + m.kz * model::eta(z, m.sigma) * (1.0 + z * (z + 2.0) / (m.sigma * m.sigma))
        };
        assert!(spread(0.8) < -0.2, "L(0.8) = {}", spread(0.8));
        let mut bound = 0.0f64;
        let mut held = (0.0, 0.0);
        let (mut checked_to, mut committed) = (0, true);
        let mut worst = 0.0f64;
        let mut lossy_first_switch = None;
        for (k, (obs, tel)) in lossless.iter().enumerate() {
            if obs.tick % 2 == 0 {
                let d = lossy.step(obs).expect("plausible");
                held = (d.telemetry.b, obs.position.x);
                let z = d.telemetry.z;
                if z * g.position.x < 0.0 && lossy_first_switch.is_none() {
                    lossy_first_switch = Some(obs.tick);
                }
                if committed {
                    let error = (z - tel.z).abs();
                    worst = worst.max(error / (bound + 1e-9));
                    assert!(
                        error <= bound + 1e-9,
                        "tick {}: z {z} against the lossless {}, {error} over the bound {bound}",
                        obs.tick,
                        tel.z
                    );
                    checked_to = obs.tick;
                }
            }
            let Some((_, next)) = lossless.get(k + 1) else {
                break;
            };
            let z_low = tel.z.abs().min(next.z.abs()) - bound * 1.01 - dt * 1e-3;
            committed = committed && z_low >= 0.4 && tel.z * next.z > 0.0;
            let delta = (held.0 - tel.b).abs()
                + m.kz * model::eta(z_low.max(0.4), m.sigma) * (held.1 - obs.position.x).abs() / l;
            bound = (spread(z_low.max(0.4)) * dt).exp() * bound + dt * delta;
        }
        let lossless_switch = lossless
            .windows(2)
            .find(|w| w[0].1.z * w[1].1.z < 0.0)
            .map(|w| w[1].0.tick)
            .expect("the lossless robot switches");
        eprintln!(
            "checked to tick {checked_to}, bound then {bound}, worst error/bound {worst}, \
             switch at tick {lossless_switch} lossless, {lossy_first_switch:?} lossy"
        );
        // The check covers the run until z has fallen to 0.4 (at 38.6 s; the switch comes
        // at 48 s, after the slow passage past the fold), and the bound is small beside the
        // lag of a robot that runs its opinion at half speed (z rises from 1 toward 1.2 in
        // the first seconds, then falls).
        assert!(
            checked_to as f64 * dt > 35.0,
            "checked only to tick {checked_to}"
        );
        assert!(bound < 0.02, "the bound grew to {bound}");
        // And it switches at the first delivered tick after the lossless robot does, or
        // one before: the hold's difference, small at the switch, moves it by a tick.
        let lossy_switch = lossy_first_switch.expect("the lossy robot switches");
        assert!(
            lossy_switch + 2 >= lossless_switch && lossy_switch <= lossless_switch + 2,
            "switch at tick {lossy_switch} against {lossless_switch}"
        );
    }

    #[test]
    fn an_agent_that_skips_ticks_keeps_pace_with_simulated_time() {
        // A robot that cannot move, with q fixed (`constant_q`): its inputs never change,
        // so holding them over a gap is exact, and an agent that skips ticks (as a slow
        // agent of a realtime world does, taking the newest observation) must have, at
        // every tick it sees, the very opinion of one that saw every tick.
        let g = constant_q(Policy::Nod, 3.0);
        let p = g.position;
        let mut every = AgentCore::new(&g).expect("plausible grant");
        let z_at: Vec<f64> = (0..3000u64)
            .map(|tick| {
                let obs = Observation {
                    patch: g.patches.patch_at(p),
                    ..observation(tick, p)
                };
                every.step(&obs).expect("plausible").telemetry.z
            })
            .collect();
        // z moves from 1 toward its equilibrium over the first tens of seconds.
        assert!(
            (z_at[0] - z_at[600]).abs() > 0.05,
            "{} {}",
            z_at[0],
            z_at[600]
        );
        let mut skipping = AgentCore::new(&g).expect("plausible grant");
        let mut gaps = ChaCha8Rng::seed_from_u64(3);
        let (mut tick, mut last) = (0u64, 0u64);
        let mut seen = 0;
        while tick < 1000 {
            let obs = Observation {
                patch: g.patches.patch_at(p),
                ..observation(tick, p)
            };
            let z = skipping.step(&obs).expect("plausible").telemetry.z;
            assert_eq!(z.to_bits(), z_at[tick as usize].to_bits(), "tick {tick}");
            seen += 1;
            last = tick;
            // Gaps of 1 to 9 ticks, and one of 3 s.
            tick += if tick == 100 {
                60
            } else {
                gaps.random_range(1..=9)
            };
        }
        assert!(seen < 300, "skipped too little: {seen} of 1000 seen");
        // A gap longer than MAX_GAP_S counts as MAX_GAP_S long: observed again 100 s after
        // tick 1000 (2 000 ticks), the opinion stands where 60 s (1 200 ticks) put it.
        let later = last + 2000;
        let z = skipping
            .step(&Observation {
                patch: g.patches.patch_at(p),
                ..observation(later, p)
            })
            .expect("plausible")
            .telemetry
            .z;
        let gap_ticks = (MAX_GAP_S / 0.05) as usize;
        assert_eq!(z.to_bits(), z_at[last as usize + 1 + gap_ticks].to_bits());
        // The same tick again, or an earlier one (a world gone back in time), carries
        // nothing over: z is where the step before left it.
        let stood = skipping.z();
        let again = skipping
            .step(&Observation {
                patch: g.patches.patch_at(p),
                ..observation(later, p)
            })
            .expect("plausible");
        assert_eq!(again.telemetry.z.to_bits(), stood.to_bits());
        let stood = skipping.z();
        let earlier = skipping
            .step(&Observation {
                patch: g.patches.patch_at(p),
                ..observation(later - 50, p)
            })
            .expect("plausible");
        assert_eq!(earlier.telemetry.z.to_bits(), stood.to_bits());
        // A re-join (after a death, or a restart from the state folder) restarts the clock
        // at the grant: the time without an agent is not integrated.
        let stood = skipping.z();
        skipping.rebind(&JoinGrant {
            tick: later + 400,
            ..g.clone()
        });
        let rejoined = skipping
            .step(&Observation {
                patch: g.patches.patch_at(p),
                ..observation(later + 400, p)
            })
            .expect("plausible");
        assert_eq!(rejoined.telemetry.z.to_bits(), stood.to_bits());
    }
}
