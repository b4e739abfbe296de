//! A simulated Gough-Stewart rig with imperfect actuators. It exposes what a
//! real rig exposes: six leg-velocity commands in, the platform pose out (to
//! be rendered into camera images). The true geometry is for ground truth.

use nalgebra::{Isometry3, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};
use serde::{Deserialize, Serialize};

use crate::{GoughStewart, KinematicsError, LegLimits, LEGS};

/// Per-leg actuator model: velocity command → leg length.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ActuatorModel {
    /// First-order lag of the motor velocity, seconds (0: none).
    pub time_constant: f64,
    /// Coulomb friction as a velocity dead band, m/s: commands below it do
    /// not move the leg and larger ones lose that much speed.
    pub friction_speed: f64,
    /// Total backlash between motor and leg, metres.
    pub backlash: f64,
    /// Speed saturation of the motor, m/s.
    pub max_speed: f64,
    /// 1σ scatter of the length reached each time a leg is driven into one
    /// of its hard stops, metres.
    pub limit_repeatability: f64,
}

impl Default for ActuatorModel {
    fn default() -> Self {
        Self::ideal()
    }
}

impl ActuatorModel {
    /// No lag, no friction, no backlash, exact stops.
    pub fn ideal() -> Self {
        Self {
            time_constant: 0.0,
            friction_speed: 0.0,
            backlash: 0.0,
            max_speed: f64::INFINITY,
            limit_repeatability: 0.0,
        }
    }

    pub fn validate(&self) -> Result<(), KinematicsError> {
        let fields = [
            ("time_constant", self.time_constant),
            ("friction_speed", self.friction_speed),
            ("backlash", self.backlash),
            ("limit_repeatability", self.limit_repeatability),
        ];
        for (name, v) in fields {
            if !v.is_finite() || v < 0.0 {
                return Err(KinematicsError::InvalidParameter {
                    name,
                    reason: format!("must be finite and >= 0, got {v}"),
                });
            }
        }
        if self.max_speed.is_nan() || self.max_speed <= 0.0 {
            return Err(KinematicsError::InvalidParameter {
                name: "max_speed",
                reason: format!("must be > 0, got {}", self.max_speed),
            });
        }
        Ok(())
    }
}

/// State of one actuator: a hexapod's prismatic leg (metres, m/s) or a
/// Delta's revolute arm (radians, rad/s). Shared so both rigs step alike.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Actuator {
    /// Motor velocity.
    speed: f64,
    /// Motor position in joint units.
    motor: f64,
    /// Joint value (what the kinematics sees).
    pub(crate) position: f64,
    /// Where the hard stops are reached this time (redrawn on each arrival).
    stop_min: f64,
    stop_max: f64,
    at_min: bool,
    at_max: bool,
}

impl Actuator {
    /// At rest at `position`; where the stops of nominal `(min, max)` will
    /// be met first is drawn from `rng` (the lower one first).
    pub(crate) fn at_rest(position: f64, nominal: (f64, f64), m: &ActuatorModel, rng: &mut ChaCha8Rng) -> Self {
        let stop_min = draw_stop(rng, m.limit_repeatability, nominal.0);
        let stop_max = draw_stop(rng, m.limit_repeatability, nominal.1);
        Self { speed: 0.0, motor: position, position, stop_min, stop_max, at_min: false, at_max: false }
    }

    /// One integration step of `h` seconds under `command`; a stop left is
    /// redrawn from `rng` around its nominal `min` or `max` (the lower one first).
    pub(crate) fn step(&mut self, m: &ActuatorModel, command: f64, h: f64, nominal: (f64, f64), rng: &mut ChaCha8Rng) {
        // Coulomb friction as a dead band, then saturation.
        let mag = (command.abs() - m.friction_speed).max(0.0).min(m.max_speed);
        let target = mag.copysign(command);
        if m.time_constant > 0.0 {
            // Exact solution of the first-order lag over one step, for the
            // speed and for the distance travelled.
            let a = (-h / m.time_constant).exp();
            self.motor += target * h + (self.speed - target) * m.time_constant * (1.0 - a);
            self.speed = target + (self.speed - target) * a;
        } else {
            self.speed = target;
            self.motor += target * h;
        }
        // Backlash: the joint follows the motor only once the play is taken up.
        let half = 0.5 * m.backlash;
        if self.motor - self.position > half {
            self.position = self.motor - half;
        } else if self.position - self.motor > half {
            self.position = self.motor + half;
        }
        // Hard stops on the joint; the motor cannot push past them either.
        let (stop_min, stop_max) = (self.stop_min, self.stop_max);
        if self.position <= stop_min {
            self.position = stop_min;
            self.motor = self.motor.max(stop_min - half);
            self.speed = self.speed.max(0.0);
            self.at_min = true;
        } else if self.position >= stop_max {
            self.position = stop_max;
            self.motor = self.motor.min(stop_max + half);
            self.speed = self.speed.min(0.0);
            self.at_max = true;
        }
        // Leaving a stop redraws where it will be met next time.
        let leave_min = self.at_min && self.position > stop_min;
        let leave_max = self.at_max && self.position < stop_max;
        if leave_min {
            self.at_min = false;
            self.stop_min = draw_stop(rng, m.limit_repeatability, nominal.0);
        }
        if leave_max {
            self.at_max = false;
            self.stop_max = draw_stop(rng, m.limit_repeatability, nominal.1);
        }
    }

    /// Which stop it is pressed against: `Some(true)` the upper one.
    pub(crate) fn at_stop(&self) -> Option<bool> {
        if self.at_max {
            Some(true)
        } else if self.at_min {
            Some(false)
        } else {
            None
        }
    }
}

/// Where a stop of nominal position `nominal` is met on this approach, for
/// a 1σ repeatability `sigma` (validated >= 0).
pub(crate) fn draw_stop(rng: &mut ChaCha8Rng, sigma: f64, nominal: f64) -> f64 {
    if sigma > 0.0 {
        // Normal::new only fails for a negative or NaN σ, excluded by validate().
        let n = Normal::new(0.0, sigma).unwrap_or_else(|_| unreachable_normal());
        nominal + n.sample(rng)
    } else {
        nominal
    }
}

/// The simulated robot.
#[derive(Debug, Clone)]
pub struct SimulatedRobot {
    truth: GoughStewart,
    limits: LegLimits,
    model: ActuatorModel,
    legs: [Actuator; LEGS],
    pose: Isometry3<f64>,
    dt: f64,
    time: f64,
    rng: ChaCha8Rng,
    /// Scheduled shifts of platform joints (fault injection), applied in time order.
    drifts: Vec<Drift>,
}

/// A shift of one platform joint B_i at a given time: the fault a monitor
/// must catch (a joint that slipped or wore).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Drift {
    /// Leg index 0..5.
    pub leg: usize,
    /// Shift of B_leg in the mobile (pattern) frame, metres.
    pub shift: Vector3<f64>,
    /// Simulated time it happens, seconds.
    pub at: f64,
}

impl SimulatedRobot {
    /// A robot of true geometry `truth` and true limits `limits`, standing at
    /// `pose` (which must be inside the limits), integrated at step `dt`.
    pub fn new(
        truth: GoughStewart,
        limits: LegLimits,
        model: ActuatorModel,
        pose: Isometry3<f64>,
        dt: f64,
        seed: u64,
    ) -> Result<Self, KinematicsError> {
        model.validate()?;
        if !(dt.is_finite() && dt > 0.0) {
            return Err(KinematicsError::InvalidParameter { name: "dt", reason: format!("must be > 0, got {dt}") });
        }
        let q = truth.leg_lengths(&pose);
        limits.check(&q)?;
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        // In leg order, min before max: the draws of the seed's stream.
        let legs = std::array::from_fn(|i| Actuator::at_rest(q[i], (limits.min[i], limits.max[i]), &model, &mut rng));
        Ok(Self { truth, limits, model, legs, pose, dt, time: 0.0, rng, drifts: Vec::new() })
    }

    /// Applies the six leg-velocity commands (m/s) for `duration` seconds,
    /// integrating the actuators at the fixed step and the pose by forward
    /// kinematics warm-started from the previous pose.
    pub fn apply(&mut self, commands: &[f64; LEGS], duration: f64) -> Result<(), KinematicsError> {
        if commands.iter().any(|c| !c.is_finite()) {
            return Err(KinematicsError::NonFinite { what: "leg-velocity command" });
        }
        let steps = (duration / self.dt).round().max(1.0) as usize;
        let h = duration / steps as f64;
        for _ in 0..steps {
            for (i, &command) in commands.iter().enumerate() {
                self.step_leg(i, command, h);
            }
            self.apply_due_drifts();
            let q = self.leg_lengths();
            let sol = self.truth.forward(&q, &self.pose)?;
            self.pose = sol.fixed_from_mobile;
            self.time += h;
        }
        Ok(())
    }

    /// Schedules a shift of the true platform joint `drift.leg` (fault
    /// injection): from `drift.at` on, the same leg lengths hold the
    /// platform where the shifted geometry puts it, so the pose jumps.
    pub fn schedule_drift(&mut self, drift: Drift) -> Result<(), KinematicsError> {
        if drift.leg >= LEGS {
            return Err(KinematicsError::InvalidParameter { name: "drift leg", reason: format!("leg index {} is not in 0..{LEGS}", drift.leg) });
        }
        if !(drift.at.is_finite() && drift.shift.iter().all(|x| x.is_finite())) {
            return Err(KinematicsError::NonFinite { what: "drift" });
        }
        self.drifts.push(drift);
        Ok(())
    }

    fn apply_due_drifts(&mut self) {
        let now = self.time;
        let truth = &mut self.truth;
        self.drifts.retain(|d| {
            if d.at <= now {
                truth.b[d.leg] += d.shift;
                false
            } else {
                true
            }
        });
    }

    fn step_leg(&mut self, i: usize, command: f64, h: f64) {
        let nominal = (self.limits.min[i], self.limits.max[i]);
        self.legs[i].step(&self.model, command, h, nominal, &mut self.rng);
    }

    /// Drives every leg to the stop named in `at_max` (true: max, false: min)
    /// at `speed` m/s, as an operator would to record a joint-limit image,
    /// and holds it there. Returns the pose reached.
    pub fn drive_to_limits(&mut self, at_max: [bool; LEGS], speed: f64) -> Result<Isometry3<f64>, KinematicsError> {
        let speed = speed.abs().max(1e-4);
        // First back off every leg a little so that each stop is a new arrival
        // (and so redrawn: the repeatability of a stop is per approach).
        let away: [f64; LEGS] = std::array::from_fn(|i| if at_max[i] { -speed } else { speed });
        let stroke = (0..LEGS).map(|i| self.limits.max[i] - self.limits.min[i]).fold(0.0, f64::max);
        let backoff = (0.05 * stroke / speed).max(self.dt);
        let cmd_to: [f64; LEGS] = std::array::from_fn(|i| if at_max[i] { speed } else { -speed });
        let travel = 1.2 * stroke / speed;
        // Large joint-space moves go in short slices so FK warm starts stay close.
        let slices = 200usize;
        for cmd in [(away, backoff), (cmd_to, travel)] {
            for _ in 0..slices {
                self.apply(&cmd.0, cmd.1 / slices as f64)?;
            }
        }
        Ok(self.pose)
    }

    /// The platform pose `fixed_from_mobile` a camera would see.
    pub fn pose(&self) -> Isometry3<f64> {
        self.pose
    }

    /// True leg lengths (ground truth, and what encoders would read).
    pub fn leg_lengths(&self) -> [f64; LEGS] {
        std::array::from_fn(|i| self.legs[i].position)
    }

    /// Which legs are pressed against a stop.
    pub fn at_stop(&self) -> [Option<bool>; LEGS] {
        std::array::from_fn(|i| self.legs[i].at_stop())
    }

    /// Simulated time, seconds.
    pub fn time(&self) -> f64 {
        self.time
    }

    pub fn truth(&self) -> &GoughStewart {
        &self.truth
    }

    pub fn limits(&self) -> &LegLimits {
        &self.limits
    }

    pub fn model(&self) -> &ActuatorModel {
        &self.model
    }

    /// A random number generator seeded from this robot's, for callers that
    /// need reproducible noise tied to it.
    pub fn fork_rng(&mut self) -> ChaCha8Rng {
        ChaCha8Rng::seed_from_u64(self.rng.random())
    }
}

fn unreachable_normal() -> Normal<f64> {
    // A unit normal always constructs.
    Normal::new(0.0, 1.0).unwrap_or_else(|_| unreachable!())
}

/// Nominal geometry plus seeded manufacturing errors: each A_i and B_i moved
/// by an isotropic Gaussian of σ `sigma` per axis.
pub fn perturbed_geometry(nominal: &GoughStewart, sigma: f64, seed: u64) -> GoughStewart {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut jitter = |p: &Vector3<f64>| {
        let e: Vector3<f64> = Vector3::from_fn(|_, _| rng.sample::<f64, _>(rand_distr::StandardNormal));
        p + e * sigma
    };
    GoughStewart { a: nominal.a.map(|p| jitter(&p)), b: nominal.b.map(|p| jitter(&p)) }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::se3::{exp_twist, pose_distance};
    use nalgebra::Vector6;

    fn robot(model: ActuatorModel, dt: f64) -> SimulatedRobot {
        let (gs, home) = crate::test_support::sample_robot();
        let q = gs.leg_lengths(&home);
        let limits = LegLimits::uniform(q[0] - 0.05, q[0] + 0.05);
        SimulatedRobot::new(gs, limits, model, home, dt, 7).expect("valid robot")
    }

    /// A scheduled shift of B_i: from its time on the same leg lengths hold
    /// the platform where the shifted geometry puts it (FK of the shifted
    /// truth), and not before. Mutation: the drift applied to `a` instead
    /// of `b`: fails at the check of B_3.
    #[test]
    fn a_scheduled_joint_shift_moves_the_platform_at_its_time() {
        let mut r = robot(ActuatorModel::ideal(), 1e-3);
        let shift = Vector3::new(1e-3, -0.5e-3, 0.2e-3);
        r.schedule_drift(Drift { leg: 2, shift, at: 0.05 }).expect("drift");
        assert!(r.schedule_drift(Drift { leg: 6, shift, at: 0.0 }).is_err(), "leg index 6 refused");
        let before = r.pose();
        r.apply(&[0.0; LEGS], 0.04).expect("apply");
        assert_eq!(r.pose(), before, "nothing moves before the drift");
        let q = r.leg_lengths();
        r.apply(&[0.0; LEGS], 0.02).expect("apply");
        let (dt, _) = pose_distance(&r.pose(), &before);
        assert!(dt > 1e-4, "the platform moved by {dt} m");
        assert_eq!(r.leg_lengths(), q, "the legs did not move");
        let mut shifted = r.truth().clone();
        assert!((shifted.b[2] - (crate::test_support::sample_robot().0.b[2] + shift)).norm() < 1e-15);
        shifted.b[2] -= shift;
        let through_shifted = r.truth().leg_lengths(&r.pose());
        let through_old = shifted.leg_lengths(&r.pose());
        for i in 0..LEGS {
            assert!((through_shifted[i] - q[i]).abs() < 1e-9, "leg {i}: {} against {}", through_shifted[i], q[i]);
        }
        assert!((through_old[2] - q[2]).abs() > 1e-4, "the old geometry no longer fits leg 3");
    }

    /// Moves at constant body twist τ for `t` seconds with commands
    /// refreshed every `period`, returns the pose error to the exact screw.
    fn screw_error(dt: f64, period: f64) -> (f64, f64) {
        let mut r = robot(ActuatorModel::ideal(), dt);
        let tau = Vector6::new(0.01, -0.02, 0.015, 0.05, -0.03, 0.08);
        let start = r.pose();
        let t_end = 0.5;
        let n = (t_end / period).round() as usize;
        for _ in 0..n {
            let pose = r.pose();
            let qd = r.truth().d_inv(&pose) * tau;
            let cmd: [f64; 6] = std::array::from_fn(|i| qd[i]);
            r.apply(&cmd, period).expect("inside workspace");
        }
        let expected = start * exp_twist(&(tau * t_end));
        pose_distance(&r.pose(), &expected)
    }

    /// Mutation: D_inv's rotation columns `u × B` for `B × u`
    /// (gough_stewart.rs) leaves the workspace (FK does not converge): fails.
    /// (Dropping the command's sign in `step_leg` passes: this twist lengthens
    /// all six legs.)
    #[test]
    fn ideal_actuators_follow_the_screw() {
        let (t1, r1) = screw_error(1e-3, 1e-3);
        let (t2, _) = screw_error(5e-4, 5e-4);
        // First-order in the command period, so halving it halves the error.
        assert!(t1 < 2e-5 && r1 < 2e-4, "screw error {t1:e} m, {r1:e} rad");
        let ratio = t1 / t2;
        assert!((1.6..2.4).contains(&ratio), "error ratio {ratio} (expected ≈ 2)");
    }

    /// Mutation: the friction as a threshold (the full command passed above
    /// it, not command − friction speed) moves 3 mm (expected 2 mm): fails.
    #[test]
    fn dead_band_blocks_slow_commands() {
        let model = ActuatorModel { friction_speed: 1e-3, ..ActuatorModel::ideal() };
        let mut r = robot(model, 1e-3);
        let q0 = r.leg_lengths();
        r.apply(&[5e-4; 6], 0.5).expect("motion");
        assert_eq!(r.leg_lengths(), q0);
        r.apply(&[3e-3, 0.0, 0.0, 0.0, 0.0, 0.0], 1.0).expect("motion");
        // Loses the friction speed: 2 mm/s for 1 s.
        assert!((r.leg_lengths()[0] - q0[0] - 2e-3).abs() < 1e-12);
    }

    /// Mutation: the full play on each side (`half = backlash`) delays the
    /// reversal by 2 mm: fails (bound 1e-9).
    #[test]
    fn backlash_delays_reversal() {
        let model = ActuatorModel { backlash: 1e-3, ..ActuatorModel::ideal() };
        let mut r = robot(model, 1e-3);
        let mut cmd = [0.0; 6];
        cmd[1] = 0.01;
        r.apply(&cmd, 0.5).expect("motion");
        let q_up = r.leg_lengths()[1];
        cmd[1] = -0.01;
        r.apply(&cmd, 0.1).expect("motion");
        // 1 mm of the 1 mm play taken up on reversal: no motion yet.
        assert!((r.leg_lengths()[1] - q_up).abs() < 1e-12);
        r.apply(&cmd, 0.1).expect("motion");
        assert!((q_up - r.leg_lengths()[1] - 1e-3).abs() < 1e-9);
    }

    /// Mutation: the lag's transient term with its sign flipped fails (bound 1e-9).
    #[test]
    fn first_order_lag_reaches_63_percent_at_tau() {
        let model = ActuatorModel { time_constant: 0.1, ..ActuatorModel::ideal() };
        let mut r = robot(model, 1e-4);
        let q0 = r.leg_lengths()[0];
        let v = 0.01;
        r.apply(&[v, 0.0, 0.0, 0.0, 0.0, 0.0], 0.1).expect("motion");
        // Position of a first-order lag under a step: v (t − T (1 − e^{−t/T})).
        let expected = v * (0.1 - 0.1 * (1.0 - (-1.0f64).exp()));
        assert!((r.leg_lengths()[0] - q0 - expected).abs() < 1e-9);
    }

    /// Mutation: the upper stop never redrawn on leaving gives a max-stop
    /// scatter of 0 (bound 0.5σ): fails; pooled over both stops, as the test
    /// was, it gave 0.7σ and passed.
    #[test]
    fn stops_hold_the_leg_and_scatter_by_the_repeatability() {
        let sigma = 1e-5;
        let model = ActuatorModel { limit_repeatability: sigma, ..ActuatorModel::ideal() };
        let mut r = robot(model, 1e-3);
        let lim = *r.limits();
        // Each stop on its own: the scatter pooled over the two would hide
        // one that is never redrawn (0.7σ pooled).
        let mut reached = [Vec::new(), Vec::new()];
        for k in 0..40 {
            let at_max = [k % 2 == 0; 6];
            r.drive_to_limits(at_max, 0.05).expect("limits reachable");
            let q = r.leg_lengths();
            let nominal = if at_max[0] { lim.max[0] } else { lim.min[0] };
            reached[usize::from(at_max[0])].push(q[0] - nominal);
            assert_eq!(r.at_stop()[0], Some(at_max[0]));
        }
        for (side, v) in ["min", "max"].iter().zip(&reached) {
            let mean = v.iter().sum::<f64>() / v.len() as f64;
            let sd = (v.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (v.len() - 1) as f64).sqrt();
            println!("{side} stop: scatter {sd:e} over {} approaches (σ {sigma:e})", v.len());
            // 20 approaches: the sample σ is within 0.5-1.6 σ with > 99.9 %.
            assert!(sd > 0.5 * sigma && sd < 1.6 * sigma, "{side} stop: scatter {sd:e} vs σ {sigma:e}");
        }
    }

    /// Mutations: B left unperturbed gives B 0 (bound 0.95-1.05e-3): fails;
    /// σ per point instead of per axis gives 5.7e-4: fails. Both passed the
    /// one-seed 0.5-1.6σ test this replaces.
    #[test]
    fn perturbation_has_the_requested_size() {
        // A and B each over 200 seeds (3600 draws each): the RMS per axis is
        // within 1/√7200 = 1.2 % of σ (1σ), so ±5 % is over 4σ. One seed's
        // 36 draws within 0.5-1.6 σ passed with B left unperturbed (0.71σ)
        // or σ applied per point instead of per axis (0.58σ).
        let r = robot(ActuatorModel::ideal(), 1e-3);
        let t = r.truth();
        let (mut sa, mut sb) = (0.0, 0.0);
        for seed in 0..200 {
            let p = perturbed_geometry(t, 1e-3, seed);
            for i in 0..6 {
                sa += (p.a[i] - t.a[i]).norm_squared();
                sb += (p.b[i] - t.b[i]).norm_squared();
            }
        }
        let (ra, rb) = ((sa / 3600.0).sqrt(), (sb / 3600.0).sqrt());
        println!("RMS per axis over 200 seeds: A {ra:e}, B {rb:e} (σ 1e-3)");
        assert!((0.95e-3..1.05e-3).contains(&ra) && (0.95e-3..1.05e-3).contains(&rb), "A {ra:e}, B {rb:e}");
    }
}
