//! The model monitor: during servo, is each leg's commanded motion
//! consistent with what vision sees through the controller's model?
//! (Section 4's closing remark: a mechanism with an exteroceptive sensor
//! can "monitor the kinematic parameters" on-line; eq. 18 in integrated
//! form, see `drive.rs`.)
//!
//! Per leg and per frame in a segment of trusted motion,
//! `z = q_i(pose) − X` (the model's leg length at the measured pose minus
//! the displacement the commands predict since the segment began) is the
//! segment's unknown offset plus noise while the model is right. If the
//! true B_i is the model's plus δ, `z = c − ᵐu_iᵀ δ`: the leg direction in
//! the mobile frame turns as the platform moves, which makes δ observable.
//! Over a sliding window of informative frames the monitor fits the
//! shifts of both joints, δA_i and δB_i (`z = c + ᶠu_iᵀ δA − ᵐu_iᵀ δB`),
//! and one offset per segment by weighted least squares, the weights from
//! vision's pose covariance projected on the leg, and tests
//! - the shift: (δA, δB) against its own covariance plus the model's stated
//!   uncertainty (χ² with as many degrees of freedom as directions the
//!   motion determines);
//! - the fit: the residual χ², which a jump (a joint that slipped) or any
//!   other inconsistency inflates.
//!
//! Either p-value below α raises an alarm on that leg at that time. An
//! alarm latches; from then on the leg's window grows from the alarm on,
//! so that its estimate measures the new geometry's shift.
//!
//! An A_i error looks almost the same as a B_i error (`ᶠu` against
//! `ᵐu = Rᵀ ᶠu`: they differ only through the platform's rotation), so
//! the two are tested together but the shift is reported as B_i's (fitted
//! alone): the fault of a platform joint that moved.

use std::collections::VecDeque;

use jointfree_kinematics::robot::ActuatorModel;
use jointfree_kinematics::{GoughStewart, Isometry3, Matrix6, Vector3, LEGS};
use nalgebra::{DMatrix, DVector, Matrix3, SymmetricEigen, Vector6};

use crate::drive::{CommandQueue, LegDrive, SegmentPoint, Segmenter};
use crate::stats::chi2_sf;

/// The monitor's settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MonitorConfig {
    /// The drives' model (the scenario's `[actuators]`, or the rig's data sheet).
    pub actuators: ActuatorModel,
    /// Frames from a command's frame to the frame period it acts in (1 for
    /// the simulated rig: q̇_k acts over [t_{k+1}, t_{k+2})).
    pub latency_frames: usize,
    /// The sliding window, in seconds of informative motion.
    pub window_s: f64,
    /// False-alarm probability of each test at each frame.
    pub alpha: f64,
    /// Commands below this multiple of the friction speed are not trusted.
    pub dead_band_margin: f64,
    /// Floor on each observation's 1σ, metres (what the pose covariance
    /// leaves out: the drive model's own accuracy).
    pub noise_floor: f64,
    /// A direction of δ counts as determined when its 1σ is below this, metres.
    pub determined_sigma: f64,
}

impl MonitorConfig {
    pub fn new(actuators: ActuatorModel) -> Self {
        Self { actuators, latency_frames: 1, window_s: 1.0, alpha: 1e-6, dead_band_margin: 2.0, noise_floor: 2e-7, determined_sigma: 1e-3 }
    }
}

/// The shift of one leg's joint as the monitor estimates it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ShiftEstimate {
    /// δB_i (true minus model), mobile frame, metres; zero along directions
    /// the motion did not determine.
    pub shift: Vector3<f64>,
    /// Its covariance (determined directions only).
    pub covariance: Matrix3<f64>,
    /// Directions determined (0-3).
    pub determined: usize,
    /// Observations and segments in the fit.
    pub observations: usize,
    pub segments: usize,
    /// Residual χ² and its degrees of freedom.
    pub chi2: f64,
    pub dof: usize,
    /// p-values of the shift and fit tests.
    pub p_shift: f64,
    pub p_fit: f64,
}

impl ShiftEstimate {
    /// 1σ per axis.
    pub fn sigma(&self) -> Vector3<f64> {
        Vector3::from_fn(|k, _| self.covariance[(k, k)].max(0.0).sqrt())
    }
}

/// Which test raised an alarm.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum AlarmTest {
    /// The shift estimate is significant against its uncertainty and the model's.
    Shift,
    /// The residuals are larger than the noise allows (a jump, or an
    /// inconsistency no shift of B_i explains).
    Fit,
}

impl AlarmTest {
    pub fn as_str(self) -> &'static str {
        match self {
            AlarmTest::Shift => "shift",
            AlarmTest::Fit => "fit",
        }
    }
}

/// An alarm: leg `leg` (0-based) inconsistent at time `t`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Alarm {
    pub leg: usize,
    pub t: f64,
    pub test: AlarmTest,
    /// The estimate that raised it.
    pub estimate: ShiftEstimate,
    /// When the fault began: the frame time from which a step of B_i
    /// explains the window best.
    pub changed_at: f64,
}

#[derive(Debug, Clone, Copy)]
struct Obs {
    t: f64,
    segment: u64,
    z: f64,
    /// ∂q/∂(A_i, B_i): (−ᶠu, ᵐu).
    h: Vector6<f64>,
    weight: f64,
}

#[derive(Debug, Clone)]
struct LegMonitor {
    drive: LegDrive,
    segments: Segmenter,
    window: VecDeque<Obs>,
    /// Set once an alarm is raised: the window then grows from it.
    alarmed_at: Option<f64>,
    /// When the fault began, as the alarm's change-point fit places it.
    changed_at: Option<f64>,
    latest: Option<ShiftEstimate>,
    /// The last estimate with every direction determined.
    determined: Option<ShiftEstimate>,
    informative_frames: usize,
}

/// One frame's monitor state, per leg.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LegState {
    /// Whether this frame's interval carried information.
    pub informative: bool,
    pub estimate: Option<ShiftEstimate>,
    pub alarmed: bool,
}

/// A measured `fixed_from_mobile` with its 6x6 covariance.
type MeasuredPose = (Isometry3<f64>, Matrix6<f64>);

/// The monitor of a whole run.
#[derive(Debug, Clone)]
pub struct Monitor {
    model: GoughStewart,
    /// The model's own uncertainty on each (A_i, B_i), 6x6 diagonal, m².
    model_covariance: [Matrix6<f64>; LEGS],
    config: MonitorConfig,
    window_frames: usize,
    commands: CommandQueue<LEGS>,
    previous: Option<(f64, Option<MeasuredPose>)>,
    legs: Vec<LegMonitor>,
    alarms: Vec<Alarm>,
}

impl Monitor {
    /// Monitors `model` (the controller's), whose A_i and B_i are uncertain
    /// by `sigma_a[i]`, `sigma_b[i]` (1σ per axis, metres; zeros for a model
    /// taken as exact), at the control `period`.
    pub fn new(model: GoughStewart, sigma_a: [[f64; 3]; LEGS], sigma_b: [[f64; 3]; LEGS], period: f64, config: MonitorConfig) -> Self {
        let model_covariance = std::array::from_fn(|i| Matrix6::from_diagonal(&Vector6::from_fn(|k, _| if k < 3 { sigma_a[i][k].powi(2) } else { sigma_b[i][k - 3].powi(2) })));
        let window_frames = ((config.window_s / period).round() as usize).max(8);
        let legs = (0..LEGS)
            .map(|_| LegMonitor {
                drive: LegDrive::new(config.actuators, config.dead_band_margin),
                segments: Segmenter::default(),
                window: VecDeque::new(),
                alarmed_at: None,
                changed_at: None,
                latest: None,
                determined: None,
                informative_frames: 0,
            })
            .collect();
        Self { model, model_covariance, config, window_frames, commands: CommandQueue::new(config.latency_frames), previous: None, legs, alarms: Vec::new() }
    }

    /// One frame: its time (s), the measured `fixed_from_mobile` with the
    /// covariance of its fixed-frame error (None: no pose), and the leg
    /// velocities sent in answer to it. Returns each leg's state.
    pub fn observe(&mut self, time: f64, measured: Option<(Isometry3<f64>, Matrix6<f64>)>, sent: &[f64; LEGS]) -> [LegState; LEGS] {
        let acting = self.commands.acting();
        self.commands.push(*sent);
        let measured = measured.filter(|(p, c)| p.translation.vector.iter().all(|x| x.is_finite()) && c.iter().all(|x| x.is_finite()));
        let previous = self.previous.replace((time, measured));
        let mut states = [LegState { informative: false, estimate: None, alarmed: false }; LEGS];
        let Some((t_prev, pose_prev)) = previous else {
            return states;
        };
        let h = time - t_prev;
        if !(h.is_finite() && h > 0.0) {
            // A repeated or out-of-order frame: start afresh.
            for leg in &mut self.legs {
                leg.segments.break_segment();
            }
            return states;
        }
        let posed = pose_prev.is_some() && measured.is_some();
        for i in 0..LEGS {
            let interval = self.legs[i].drive.step(acting[i], h);
            let (start, point) = self.legs[i].segments.advance(&interval, posed);
            states[i].informative = point.is_some();
            if let (Some(p), Some((pose, cov))) = (start, pose_prev) {
                let obs = self.observation(i, t_prev, &pose, &cov, p);
                self.legs[i].window.push_back(obs);
            }
            if let (Some(p), Some((pose, cov))) = (point, measured) {
                let obs = self.observation(i, time, &pose, &cov, p);
                let leg = &mut self.legs[i];
                leg.window.push_back(obs);
                leg.informative_frames += 1;
                if leg.changed_at.is_none() {
                    while leg.window.len() > self.window_frames {
                        leg.window.pop_front();
                    }
                }
                match leg.changed_at {
                    None => {
                        let Some(e) = fit(&leg.window, &self.model_covariance[i], &self.config) else { continue_leg(leg, &mut states[i]); continue };
                        leg.latest = Some(e);
                        if e.determined == 3 {
                            leg.determined = Some(e);
                        }
                        let test = if e.p_fit < self.config.alpha {
                            Some(AlarmTest::Fit)
                        } else if e.p_shift < self.config.alpha {
                            Some(AlarmTest::Shift)
                        } else {
                            None
                        };
                        if let Some(test) = test {
                            // From now on the fault's size: B_i stepped at the
                            // time in the window that explains the data best
                            // (the same segments go on: a jump of z inside a
                            // segment is the strongest evidence of all).
                            let change = change_point(&leg.window, &self.config);
                            self.alarms.push(Alarm { leg: i, t: time, test, estimate: e, changed_at: change });
                            leg.alarmed_at = Some(time);
                            leg.changed_at = Some(change);
                            leg.latest = step_fit(&leg.window, change, &self.config);
                            leg.determined = leg.latest.filter(|e| e.determined == 3);
                        }
                    }
                    Some(change) => {
                        while leg.window.len() > 20 * self.window_frames {
                            leg.window.pop_front();
                        }
                        leg.latest = step_fit(&leg.window, change, &self.config);
                        if let Some(e) = leg.latest.filter(|e| e.determined == 3) {
                            leg.determined = Some(e);
                        }
                    }
                }
            }
            let leg = &self.legs[i];
            states[i].estimate = leg.latest;
            states[i].alarmed = leg.alarmed_at.is_some();
        }
        states
    }

    fn observation(&self, leg: usize, time: f64, pose: &Isometry3<f64>, cov: &Matrix6<f64>, point: SegmentPoint) -> Obs {
        let rb = pose.rotation * self.model.b[leg];
        let l = rb + pose.translation.vector - self.model.a[leg];
        let q = l.norm();
        let uf = l / q;
        // dq over the fixed-frame pose error (δt, δθ): ᶠuᵀ δt + (R B × ᶠu)ᵀ δθ.
        let mut j = Vector6::zeros();
        j.fixed_rows_mut::<3>(0).copy_from(&uf);
        j.fixed_rows_mut::<3>(3).copy_from(&rb.cross(&uf));
        let var = (j.transpose() * cov * j)[(0, 0)].max(0.0) + self.config.noise_floor * self.config.noise_floor;
        let mut h = Vector6::zeros();
        h.fixed_rows_mut::<3>(0).copy_from(&(-uf));
        h.fixed_rows_mut::<3>(3).copy_from(&(pose.rotation.inverse() * uf));
        Obs { t: time, segment: point.segment, z: q - point.displacement, h, weight: 1.0 / var }
    }

    /// Every alarm so far, in time order.
    pub fn alarms(&self) -> &[Alarm] {
        &self.alarms
    }

    /// Leg `i`'s latest estimate with every direction determined (the
    /// latest of any kind when none was).
    pub fn estimate(&self, i: usize) -> Option<ShiftEstimate> {
        self.legs[i].determined.or(self.legs[i].latest)
    }

    /// Informative frames seen on leg `i`.
    pub fn informative_frames(&self, i: usize) -> usize {
        self.legs[i].informative_frames
    }

    /// When leg `i`'s fault began, as its alarm placed it.
    pub fn changed_at(&self, i: usize) -> Option<f64> {
        self.legs[i].changed_at
    }

    /// When leg `i` raised its alarm, if it did.
    pub fn alarmed_at(&self, i: usize) -> Option<f64> {
        self.legs[i].alarmed_at
    }
}

fn continue_leg(leg: &LegMonitor, state: &mut LegState) {
    state.estimate = leg.latest;
    state.alarmed = leg.alarmed_at.is_some();
}

/// The time from which a step of B_i explains the window best (least
/// residual χ²), among its frames' times.
fn change_point(window: &VecDeque<Obs>, config: &MonitorConfig) -> f64 {
    let mut best = (f64::INFINITY, window.back().map_or(0.0, |o| o.t));
    let mut times: Vec<f64> = window.iter().map(|o| o.t).collect();
    times.dedup();
    for &t in &times {
        if let Some(e) = step_fit(window, t, config) {
            if e.chi2 < best.0 {
                best = (e.chi2, t);
            }
        }
    }
    best.1
}

/// B_i alone, shifted from time `change` on: `z = c_segment − [t ≥ change] ᵐuᵀ δB`.
fn step_fit(window: &VecDeque<Obs>, change: f64, config: &MonitorConfig) -> Option<ShiftEstimate> {
    let stepped: VecDeque<Obs> = window
        .iter()
        .map(|o| {
            let mut o = *o;
            // Only B's columns, and only after the change.
            let b = if o.t >= change { o.h.fixed_rows::<3>(3).into_owned() } else { Vector3::zeros() };
            o.h = Vector6::zeros();
            o.h.fixed_rows_mut::<3>(3).copy_from(&b);
            o
        })
        .collect();
    // With no prior, the shift test says whether the step is significant.
    fit(&stepped, &Matrix6::zeros(), config)
}

/// Weighted least squares of `z = c_segment − hᵀ (δA, δB)` over the window.
///
/// The tests use the fit of both joints: an A_i error is almost, not
/// quite, a B_i error, and a fit of B_i alone would push what it cannot
/// explain into its weak directions. The reported shift is the fit of B_i
/// alone (the fault the monitor names: the platform joint moved), since
/// the two together are confounded along the platform's translation.
fn fit(window: &VecDeque<Obs>, model_cov: &Matrix6<f64>, config: &MonitorConfig) -> Option<ShiftEstimate> {
    // Per-segment weighted means, to eliminate the offsets.
    let mut means: Vec<(u64, f64, f64, Vector6<f64>)> = Vec::new();
    for o in window {
        match means.iter_mut().find(|m| m.0 == o.segment) {
            Some(m) => {
                m.1 += o.weight;
                m.2 += o.weight * o.z;
                m.3 += o.weight * o.h;
            }
            None => means.push((o.segment, o.weight, o.weight * o.z, o.weight * o.h)),
        }
    }
    let segments = means.len();
    let n = window.len();
    if n <= segments {
        return None;
    }
    let mut info = Matrix6::zeros();
    let mut rhs = Vector6::zeros();
    let mut zz = 0.0;
    for o in window {
        let m = means.iter().find(|m| m.0 == o.segment)?;
        let z = o.z - m.2 / m.1;
        let h = o.h - m.3 / m.1;
        info += o.weight * h * h.transpose();
        rhs -= o.weight * z * h;
        zz += o.weight * z * z;
    }
    // Both joints, along the directions the motion determines: a shift
    // that it leaves uncertain by more than `determined_sigma` is not
    // tested (the linear model is good to about that size, and such a
    // direction is not a measurement).
    let eig = SymmetricEigen::new(info);
    let min_info = 1.0 / (config.determined_sigma * config.determined_sigma);
    let top = eig.eigenvalues.max();
    let kept: Vec<usize> = (0..6).filter(|&k| eig.eigenvalues[k] > (top * 1e-12).max(min_info)).collect();
    let k = kept.len();
    let mut explained = 0.0;
    let mut statistic = 0.0;
    if k > 0 {
        let v = DMatrix::from_fn(6, k, |r, c| eig.eigenvectors[(r, kept[c])]);
        let d = DVector::from_fn(k, |c, _| v.column(c).dot(&DVector::from_column_slice(rhs.as_slice())) / eig.eigenvalues[kept[c]]);
        explained = (0..k).map(|c| d[c] * d[c] * eig.eigenvalues[kept[c]]).sum::<f64>();
        // d ~ N(0, Λ⁻¹ + Vᵀ Σ_model V) while the model holds.
        let prior = v.transpose() * DMatrix::from_fn(6, 6, |r, c| model_cov[(r, c)]) * &v;
        let c = DMatrix::from_fn(k, k, |r, cc| if r == cc { 1.0 / eig.eigenvalues[kept[r]] } else { 0.0 }) + prior;
        statistic = c.cholesky().map(|ch| d.dot(&ch.solve(&d))).unwrap_or(f64::INFINITY);
    }
    let chi2 = (zz - explained).max(0.0);
    let dof = n - segments - k;
    // B alone, for the reported shift.
    let nbb = info.fixed_view::<3, 3>(3, 3).into_owned();
    let rb = rhs.fixed_rows::<3>(3).into_owned();
    let eb = SymmetricEigen::new(nbb);
    let mut shift = Vector3::zeros();
    let mut covariance = Matrix3::zeros();
    let mut determined = 0;
    for j in 0..3 {
        let l = eb.eigenvalues[j];
        if l > min_info {
            let v = eb.eigenvectors.column(j).into_owned();
            shift += v * (v.dot(&rb) / l);
            covariance += v * v.transpose() / l;
            determined += 1;
        }
    }
    Some(ShiftEstimate {
        shift,
        covariance,
        determined,
        observations: n,
        segments,
        chi2,
        dof,
        p_shift: if k > 0 { chi2_sf(statistic, k as f64) } else { 1.0 },
        p_fit: if dof > 0 { chi2_sf(chi2, dof as f64) } else { 1.0 },
    })
}
