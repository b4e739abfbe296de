//! What the legs did, from what they were told: the commanded leg
//! velocities passed through the drives' model (lag, friction dead band,
//! saturation, backlash), and which frames say something about geometry.
//!
//! The differential method (eq. 18) compares commanded joint velocities
//! with D_inv_i · the measured twist. Differentiating vision's poses
//! multiplies their noise by the frame rate; integrating instead compares,
//! over a stretch of steady motion, the leg's displacement predicted from
//! its commands with `q_i(pose_end) − q_i(pose_start)`: the same
//! information, with the noise of two poses instead of a sum of
//! differences. Such a stretch is a [`Segment`]: it ends wherever the drive
//! model cannot be trusted to the micrometre (the command in or near the
//! dead band, a reversal taking up the backlash, a frame without a pose),
//! and each segment has its own unknown offset (no joint sensor says where
//! the leg was).

use jointfree_kinematics::robot::ActuatorModel;

/// One leg's drive, predicted from its commands with the same model as the
/// simulated robot's (`kinematics::robot`), but over whole frames.
#[derive(Debug, Clone)]
pub struct LegDrive {
    model: ActuatorModel,
    /// Predicted motor speed, m/s (the lag's state).
    speed: f64,
    /// Motor position minus leg length, within ±backlash/2, once known.
    play: Option<f64>,
    /// Motor travel since the play was last unknown, to learn it.
    travel: f64,
    dead_band_margin: f64,
}

/// What one frame interval did to a leg.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Interval {
    /// Predicted change of the leg length, metres.
    pub displacement: f64,
    /// Whether the prediction holds to the drive model's accuracy: the
    /// command well out of the dead band, the backlash taken up in the
    /// direction of motion from the start, and no reversal of the motor
    /// within the interval.
    pub informative: bool,
    /// Direction of motion (−1, 0, 1).
    pub sign: i8,
}

impl LegDrive {
    /// A drive at rest, its backlash play unknown. Commands below
    /// `dead_band_margin` times the friction speed are not trusted.
    pub fn new(model: ActuatorModel, dead_band_margin: f64) -> Self {
        Self { model, speed: 0.0, play: None, travel: 0.0, dead_band_margin }
    }

    /// The drive under `command` (m/s) for `h` seconds.
    pub fn step(&mut self, command: f64, h: f64) -> Interval {
        let m = &self.model;
        let mag = (command.abs() - m.friction_speed).max(0.0).min(m.max_speed);
        let target = mag.copysign(command);
        let (motor, speed) = if m.time_constant > 0.0 {
            // The exact solution of the first-order lag over the interval,
            // as the simulator integrates it step by step.
            let a = (-h / m.time_constant).exp();
            (target * h + (self.speed - target) * m.time_constant * (1.0 - a), target + (self.speed - target) * a)
        } else {
            (target * h, target)
        };
        let reversed = self.speed * speed < 0.0 || (self.speed != 0.0 && target * self.speed < 0.0);
        self.speed = speed;
        let half = 0.5 * m.backlash;
        let (displacement, engaged) = match self.play {
            Some(p) => {
                // Engaged: the play sits at the end that pushes this way.
                let engaged = half == 0.0 || (motor > 0.0 && p >= half - 1e-15) || (motor < 0.0 && p <= -half + 1e-15);
                let q = p + motor;
                let (leg, play) = if q > half {
                    (q - half, half)
                } else if q < -half {
                    (q + half, -half)
                } else {
                    (0.0, q)
                };
                self.play = Some(play);
                (leg, engaged)
            }
            None => {
                // Where the play stands is unknown until the motor has gone
                // a whole backlash one way: the leg's motion meanwhile too.
                if self.travel * motor < 0.0 {
                    self.travel = 0.0;
                }
                self.travel += motor;
                if self.travel.abs() >= m.backlash {
                    self.play = Some(half.copysign(self.travel));
                }
                (0.0, false)
            }
        };
        let sign = if displacement > 0.0 {
            1
        } else if displacement < 0.0 {
            -1
        } else {
            0
        };
        let out_of_dead_band = command.abs() > self.dead_band_margin * m.friction_speed && target != 0.0;
        Interval { displacement, informative: engaged && out_of_dead_band && !reversed && sign != 0, sign }
    }
}

/// Splits one leg's frames into segments of trusted motion.
#[derive(Debug, Clone, Default)]
pub struct Segmenter {
    /// Id, direction, and the displacement accumulated since its first frame.
    current: Option<(u64, i8, f64)>,
    next_id: u64,
}

/// A frame's place in a segment: `displacement` since the segment's first
/// frame, predicted from the commands.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SegmentPoint {
    pub segment: u64,
    pub displacement: f64,
}

impl Segmenter {
    /// The interval from the previous frame to this one. `posed`: whether
    /// both frames have a pose. Returns the points to record: none (no
    /// information), this frame's (the segment goes on) or the previous
    /// frame's then this one's (a new segment starts).
    pub fn advance(&mut self, interval: &Interval, posed: bool) -> (Option<SegmentPoint>, Option<SegmentPoint>) {
        if !(interval.informative && posed) {
            self.current = None;
            return (None, None);
        }
        match &mut self.current {
            Some((id, sign, x)) if *sign == interval.sign => {
                *x += interval.displacement;
                (None, Some(SegmentPoint { segment: *id, displacement: *x }))
            }
            _ => {
                let id = self.next_id;
                self.next_id += 1;
                self.current = Some((id, interval.sign, interval.displacement));
                (Some(SegmentPoint { segment: id, displacement: 0.0 }), Some(SegmentPoint { segment: id, displacement: interval.displacement }))
            }
        }
    }

    /// Ends the current segment (the next informative interval starts one).
    pub fn break_segment(&mut self) {
        self.current = None;
    }
}

/// The commands acting over each frame interval, from those sent: a rig
/// applies a command `latency` frames after the frame it answers, for one
/// frame period.
#[derive(Debug, Clone)]
pub struct CommandQueue<const N: usize> {
    sent: std::collections::VecDeque<[f64; N]>,
    latency: usize,
}

impl<const N: usize> CommandQueue<N> {
    pub fn new(latency: usize) -> Self {
        Self { sent: std::collections::VecDeque::new(), latency }
    }

    /// The command that acted from the previous frame to the frame now
    /// arriving (zero before any); call before [`Self::push`] of this frame's.
    pub fn acting(&self) -> [f64; N] {
        // `sent` holds the previous frames' commands, newest last.
        let n = self.sent.len();
        if n > self.latency {
            self.sent[n - 1 - self.latency]
        } else {
            [0.0; N]
        }
    }

    /// The command sent at this frame.
    pub fn push(&mut self, command: [f64; N]) {
        self.sent.push_back(command);
        while self.sent.len() > self.latency + 1 {
            self.sent.pop_front();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use jointfree_kinematics::robot::SimulatedRobot;
    use jointfree_kinematics::{GoughStewart, Isometry3, LegLimits, Vector3, LEGS};

    fn rig() -> (GoughStewart, Isometry3<f64>) {
        let a = std::array::from_fn(|i| {
            let t = (i / 2) as f64 * 2.0 * std::f64::consts::PI / 3.0 + if i % 2 == 0 { -0.1 } else { 0.1 };
            Vector3::new(0.2 * t.cos(), 0.2 * t.sin(), 0.0)
        });
        let b = std::array::from_fn(|i| {
            let t = ((i + 1) % 6 / 2) as f64 * 2.0 * std::f64::consts::PI / 3.0 + std::f64::consts::PI / 3.0 + if i % 2 == 0 { 0.1 } else { -0.1 };
            Vector3::new(0.17 * t.cos(), 0.17 * t.sin(), 0.0)
        });
        (GoughStewart::new(a, b), Isometry3::translation(0.0, 0.0, 0.30))
    }

    /// The prediction against the simulated robot (an independent
    /// integration at its 1 ms step, with its own backlash and stops): over
    /// the informative intervals of a varied command sequence the predicted
    /// leg displacement matches the true one to 1e-12 m.
    /// Mutation: the lag's distance term dropped (`target * h` only): worst
    /// error 4.4e-5 m, fails; the dead-band subtraction dropped: 8.1e-6 m.
    #[test]
    fn the_drive_model_predicts_the_simulated_legs_where_it_says_it_does() {
        let (gs, pose) = rig();
        let model = ActuatorModel { time_constant: 0.02, friction_speed: 2e-4, backlash: 2e-5, max_speed: 0.05, limit_repeatability: 0.0 };
        let mut robot = SimulatedRobot::new(gs, LegLimits::uniform(0.2, 0.5), model, pose, 1e-3, 1).expect("robot");
        let mut drives: Vec<LegDrive> = (0..LEGS).map(|_| LegDrive::new(model, 2.0)).collect();
        let h = 0.01;
        let (mut informative, mut worst) = (0, 0.0f64);
        for k in 0..300 {
            let t = k as f64 * h;
            let cmd: [f64; LEGS] = std::array::from_fn(|i| 0.01 * (t * (1.0 + 0.3 * i as f64) + i as f64).sin() + if k % 50 < 3 { 1e-4 } else { 0.0 });
            let before = robot.leg_lengths();
            robot.apply(&cmd, h).expect("apply");
            let after = robot.leg_lengths();
            for i in 0..LEGS {
                let iv = drives[i].step(cmd[i], h);
                if iv.informative {
                    informative += 1;
                    worst = worst.max((iv.displacement - (after[i] - before[i])).abs());
                }
            }
        }
        assert!(informative > 1200, "only {informative} informative intervals of 1800");
        assert!(worst < 1e-12, "worst prediction error {worst:e} m");
    }

    /// In the dead band, at rest and through a reversal nothing is
    /// informative; a steady command is, once the play is taken up.
    /// Mutation: `informative` ignoring the dead band (`out_of_dead_band =
    /// target != 0.0`): fails at the 1.5x command.
    #[test]
    fn the_dead_band_rest_and_reversals_carry_no_information() {
        let model = ActuatorModel { time_constant: 0.0, friction_speed: 1e-3, backlash: 1e-4, max_speed: 1.0, limit_repeatability: 0.0 };
        let mut d = LegDrive::new(model, 2.0);
        assert!(!d.step(0.0, 0.01).informative, "at rest");
        // 0.02 m/s: 0.19 mm a frame; the first frame takes up the unknown play.
        assert!(!d.step(0.02, 0.01).informative, "play unknown");
        let iv = d.step(0.02, 0.01);
        assert!(iv.informative && (iv.displacement - (0.019 * 0.01)).abs() < 1e-15, "{iv:?}");
        // The same direction, the play taken up, but 1.5x the friction speed:
        // the leg moves (0.5 mm/s) by the model, but too near the dead band.
        let slow = d.step(1.5e-3, 0.01);
        assert!(!slow.informative && (slow.displacement - 0.5e-5).abs() < 1e-15, "{slow:?}");
        let back = d.step(-0.02, 0.01);
        assert!(!back.informative, "reversal: the play is taken up first");
        assert!((back.displacement + (0.019 * 0.01 - 1e-4)).abs() < 1e-15, "{back:?}");
        assert!(d.step(-0.02, 0.01).informative);
        let mut s = Segmenter::default();
        let go = Interval { displacement: 1e-4, informative: true, sign: 1 };
        let (start, p) = s.advance(&go, true);
        assert_eq!((start.map(|p| p.displacement), p.map(|p| p.displacement)), (Some(0.0), Some(1e-4)));
        assert_eq!(s.advance(&go, true), (None, Some(SegmentPoint { segment: 0, displacement: 2e-4 })));
        assert_eq!(s.advance(&go, false), (None, None), "a frame without a pose ends the segment");
        assert_eq!(s.advance(&go, true).0.map(|p| p.segment), Some(1));
    }

    /// Mutation: `acting` returning the newest command (no latency): fails.
    #[test]
    fn commands_act_one_frame_late() {
        let mut q = CommandQueue::<1>::new(1);
        assert_eq!(q.acting(), [0.0]);
        q.push([1.0]);
        assert_eq!(q.acting(), [0.0], "the first command acts from the next frame on");
        q.push([2.0]);
        assert_eq!(q.acting(), [1.0]);
        let mut z = CommandQueue::<1>::new(0);
        z.push([3.0]);
        assert_eq!(z.acting(), [3.0]);
    }
}
