//! `jointfree servo --monitor` and `--inject-drift`: the model monitor
//! (`jointfree_calib::monitor`) fed from the loop, its JSON, MCAP topics
//! and plot; and the fault it is tested against.

use anyhow::{anyhow, bail, Result};
use jointfree_calib::monitor::{Alarm, Monitor, MonitorConfig, ShiftEstimate};
use jointfree_kinematics::robot::{ActuatorModel, Drift};
use jointfree_kinematics::{GoughStewart, Vector3, LEGS};
use jointfree_rig::FrameRecord;
use serde_json::json;

use crate::mcap_log::MonitorLeg;

/// The monitor's arguments of `jointfree servo`.
#[derive(Debug, Clone, clap::Args)]
pub struct MonitorArgs {
    /// Watch the kinematic model during the run: each leg's commanded
    /// motion against the displacement vision sees through the model
    /// (eq. 18); an alarm names the leg and the time when they disagree
    /// beyond the uncertainty. Adds `monitor` to --json, `/monitor/legN` to
    /// the MCAP log and monitor.png to --plots.
    #[arg(long)]
    pub monitor: bool,
    /// The monitor's sliding window, in seconds of informative motion.
    #[arg(long, default_value_t = 1.0)]
    pub monitor_window: f64,
    /// False-alarm probability of each of the monitor's tests at each frame.
    #[arg(long, default_value_t = 1e-6)]
    pub monitor_alpha: f64,
    /// The model's own 1σ per axis on every A_i and B_i, m. Default: the
    /// calibration's sigma_a and sigma_b (--calib), or the scenario's
    /// manufacturing σ for the CAD model.
    #[arg(long)]
    pub monitor_model_sigma: Option<f64>,
    /// Fault injection: at simulated time T (s), shift the true platform
    /// joint B_LEG (legs 1-6) by (DX, DY, DZ) metres in the pattern frame.
    /// Repeatable. The simulator only.
    #[arg(long, value_name = "LEG:DX,DY,DZ@T", allow_hyphen_values = true)]
    pub inject_drift: Vec<String>,
}

/// Parses `LEG:DX,DY,DZ@T` (leg 1-based).
pub fn parse_drift(text: &str) -> Result<Drift> {
    let bad = |why: &str| anyhow!("--inject-drift {text:?}: {why}; expected LEG:DX,DY,DZ@T, e.g. 3:0.001,0,0@0.5");
    let (leg, rest) = text.split_once(':').ok_or_else(|| bad("no `:` after the leg"))?;
    let (shift, at) = rest.split_once('@').ok_or_else(|| bad("no `@T`"))?;
    let leg: usize = leg.trim().parse().map_err(|_| bad("the leg is not a number"))?;
    if !(1..=LEGS).contains(&leg) {
        return Err(bad("legs are numbered 1 to 6"));
    }
    let v: Vec<f64> = shift.split(',').map(|x| x.trim().parse::<f64>()).collect::<Result<_, _>>().map_err(|_| bad("the shift is not three numbers"))?;
    if v.len() != 3 || v.iter().any(|x| !x.is_finite()) {
        return Err(bad("the shift must be three finite numbers (metres)"));
    }
    let at: f64 = at.trim().parse().map_err(|_| bad("T is not a number"))?;
    if !(at.is_finite() && at >= 0.0) {
        return Err(bad("T must be a time >= 0 s"));
    }
    Ok(Drift { leg: leg - 1, shift: Vector3::new(v[0], v[1], v[2]), at })
}

/// The monitor of a run, and what it saw frame by frame (for the plot).
pub struct RunMonitor {
    pub monitor: Monitor,
    pub config: MonitorConfig,
    /// How the model's uncertainty was set, for the summary.
    pub model_sigma_source: String,
    pub history: Vec<(f64, [MonitorLeg; LEGS])>,
}

/// A calibration's 1σ on each leg's A_i and B_i, metres: (sigma_a, sigma_b).
pub type LegSigmas = ([[f64; 3]; LEGS], [[f64; 3]; LEGS]);

impl RunMonitor {
    /// `sigmas`: the calibration's (sigma_a, sigma_b) where it gives them.
    pub fn new(args: &MonitorArgs, model: &GoughStewart, sigmas: Option<LegSigmas>, manufacturing_sigma: f64, actuators: ActuatorModel, period: f64) -> Result<Self> {
        if !(args.monitor_window.is_finite() && args.monitor_window > 0.0) {
            bail!("--monitor-window must be > 0 s, got {}", args.monitor_window);
        }
        if !(args.monitor_alpha > 0.0 && args.monitor_alpha < 1.0) {
            bail!("--monitor-alpha must be in (0, 1), got {}", args.monitor_alpha);
        }
        let (sa, sb, source) = match (args.monitor_model_sigma, sigmas) {
            (Some(s), _) => {
                if !(s.is_finite() && s >= 0.0) {
                    bail!("--monitor-model-sigma must be >= 0 m, got {s}");
                }
                ([[s; 3]; LEGS], [[s; 3]; LEGS], format!("--monitor-model-sigma {s}"))
            }
            (None, Some((a, b))) => (a, b, "the calibration's sigma_a, sigma_b".to_string()),
            (None, None) => ([[manufacturing_sigma; 3]; LEGS], [[manufacturing_sigma; 3]; LEGS], format!("the scenario's manufacturing σ {manufacturing_sigma} m")),
        };
        let mut config = MonitorConfig::new(actuators);
        config.window_s = args.monitor_window;
        config.alpha = args.monitor_alpha;
        Ok(Self { monitor: Monitor::new(model.clone(), sa, sb, period, config), config, model_sigma_source: source, history: Vec::new() })
    }

    /// Feeds one loop frame (the final rest frame, where no command was
    /// sent, is skipped); returns the legs' states as logged.
    pub fn observe(&mut self, r: &FrameRecord) -> Option<[MonitorLeg; LEGS]> {
        r.status?;
        let measured = match (r.measured, r.measured_covariance) {
            (Some(p), Some(c)) => Some((p, c)),
            _ => None,
        };
        let states = self.monitor.observe(r.time, measured, &r.q_dot);
        let legs: [MonitorLeg; LEGS] = std::array::from_fn(|i| {
            let s = &states[i];
            let (shift, sigma, determined, p_shift, p_fit) = match &s.estimate {
                Some(e) => (e.shift.iter().copied().collect(), e.sigma().iter().copied().collect(), e.determined as u32, e.p_shift, e.p_fit),
                None => (Vec::new(), Vec::new(), 0, 1.0, 1.0),
            };
            MonitorLeg { time_s: r.time, informative: s.informative, shift_m: shift, sigma_m: sigma, determined, p_shift, p_fit, alarm: s.alarmed }
        });
        self.history.push((r.time, legs.clone()));
        Some(legs)
    }

    /// `monitor` of the --json summary.
    pub fn summary(&self) -> serde_json::Value {
        let alarms: Vec<_> = self.monitor.alarms().iter().map(alarm_json).collect();
        let legs: Vec<_> = (0..LEGS)
            .map(|i| {
                let mut v = estimate_json(self.monitor.estimate(i).as_ref());
                v["leg"] = json!(i + 1);
                v["informative_frames"] = json!(self.monitor.informative_frames(i));
                v["alarm_t"] = json!(self.monitor.alarmed_at(i));
                v["changed_at"] = json!(self.monitor.changed_at(i));
                v
            })
            .collect();
        json!({
            "alarms": alarms,
            "legs": legs,
            "window_s": self.config.window_s,
            "alpha": self.config.alpha,
            "model_sigma": self.model_sigma_source,
            "latency_frames": self.config.latency_frames,
        })
    }
}

/// Unit vectors along which the motion left the shift undetermined (the
/// estimate is zero there: it is the shift's projection on the others).
fn undetermined(e: &ShiftEstimate) -> Vec<[f64; 3]> {
    let eig = nalgebra::SymmetricEigen::new(e.covariance);
    let mut order: Vec<usize> = (0..3).collect();
    order.sort_by(|&x, &y| eig.eigenvalues[y].total_cmp(&eig.eigenvalues[x]));
    order.iter().skip(e.determined).map(|&j| std::array::from_fn(|k| eig.eigenvectors[(k, j)])).collect()
}

fn estimate_json(e: Option<&ShiftEstimate>) -> serde_json::Value {
    match e {
        Some(e) => json!({
            "undetermined": undetermined(e),
            "shift": [e.shift.x, e.shift.y, e.shift.z],
            "sigma": [e.sigma().x, e.sigma().y, e.sigma().z],
            "shift_norm": e.shift.norm(),
            // Singular along the directions the motion did not determine.
            "covariance": (0..3).map(|r| (0..3).map(|c| e.covariance[(r, c)]).collect::<Vec<_>>()).collect::<Vec<_>>(),
            "determined": e.determined,
            "observations": e.observations,
            "segments": e.segments,
            "chi2_per_dof": if e.dof > 0 { e.chi2 / e.dof as f64 } else { 0.0 },
            "p_shift": e.p_shift,
            "p_fit": e.p_fit,
        }),
        None => json!({"shift": null, "sigma": null, "determined": 0}),
    }
}

fn alarm_json(a: &Alarm) -> serde_json::Value {
    let mut v = estimate_json(Some(&a.estimate));
    v["leg"] = json!(a.leg + 1);
    v["t"] = json!(a.t);
    v["test"] = json!(a.test.as_str());
    v["changed_at"] = json!(a.changed_at);
    v
}
