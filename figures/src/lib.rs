//! The README's figures, recorded where they are measured and asserted.
//!
//! A test or benchmark that measures a figure the README quotes records it
//! with [`figure!`]: a key, the value, its unit, the bound the test holds it
//! to and the goal, and (from the macro) the file and test that measured it.
//! [`Figure::check`] records the figure and asserts it against the same
//! bound, so that the bound the README prints is the one that is asserted.
//!
//! # What it takes and gives
//! When the environment names a file in `JOINTFREE_FIGURES`, every recorded
//! figure is appended to it as one JSON line (one `write` per line, so the
//! tests of one binary and several binaries can share the file); otherwise
//! recording costs nothing and writes nothing. `jointfree report` reads the
//! lines, groups them by key (several noise draws of one figure give its
//! mean and range) and writes the README's tables (`scripts/report`).
//!
//! # Conventions
//! Values are in the unit named beside them (SI where it is a length or a
//! time, or a ratio `x`, or pixels `px`). Keys are dotted, their first part
//! names the README table: `accuracy.*` or `speed.*`. A non-finite value is
//! written as `null`, never as NaN.

use std::io::Write;

/// One measured figure; build it with [`figure!`].
#[derive(Debug, Clone)]
pub struct Figure {
    key: String,
    value: f64,
    what: String,
    unit: String,
    digits: usize,
    spread: Option<(f64, f64)>,
    at_most: Option<f64>,
    at_least: Option<f64>,
    bound_why: String,
    goal_at_most: Option<f64>,
    goal_at_least: Option<f64>,
    baseline: Option<(String, f64)>,
    note: String,
    test: String,
}

/// A figure measured here: `figure!("accuracy.vision.pose_bound.9dots", ratio)`.
/// It names the file and the test (libtest names each test's thread after it).
#[macro_export]
macro_rules! figure {
    ($key:expr, $value:expr) => {
        $crate::Figure::new($key, $value, file!())
    };
}

impl Figure {
    /// Use [`figure!`], which fills in the file.
    pub fn new(key: impl Into<String>, value: f64, file: &str) -> Self {
        let test = match std::thread::current().name() {
            Some(name) if name != "main" => format!("{file} {}", name.rsplit("::").next().unwrap_or(name)),
            _ => file.to_string(),
        };
        Self {
            key: key.into(),
            value,
            what: String::new(),
            unit: String::new(),
            digits: 3,
            spread: None,
            at_most: None,
            at_least: None,
            bound_why: String::new(),
            goal_at_most: None,
            goal_at_least: None,
            baseline: None,
            note: String::new(),
            test,
        }
    }
    /// What the figure is, as the README's row says it.
    pub fn what(mut self, what: impl Into<String>) -> Self {
        self.what = what.into();
        self
    }
    /// Its unit: `px`, `mm`, `x` (a ratio), `ms`, `fps`, `Hz`, `%`...
    pub fn unit(mut self, unit: impl Into<String>) -> Self {
        self.unit = unit.into();
        self
    }
    /// Decimals to print.
    pub fn digits(mut self, digits: usize) -> Self {
        self.digits = digits;
        self
    }
    /// The range over the draws or cases this one test measured.
    pub fn spread(mut self, lo: f64, hi: f64) -> Self {
        self.spread = Some((lo, hi));
        self
    }
    /// The test holds the value at or below `bound`; `why` says where the
    /// bound comes from (the spread over seeds, the goal).
    pub fn at_most(mut self, bound: f64, why: impl Into<String>) -> Self {
        self.at_most = Some(bound);
        self.bound_why = why.into();
        self
    }
    /// The test holds the value at or above `bound`.
    pub fn at_least(mut self, bound: f64, why: impl Into<String>) -> Self {
        self.at_least = Some(bound);
        self.bound_why = why.into();
        self
    }
    /// The project's goal for it (may be missed: the README shows the gap).
    pub fn goal_at_most(mut self, goal: f64) -> Self {
        self.goal_at_most = Some(goal);
        self
    }
    /// The project's goal for it, as a minimum.
    pub fn goal_at_least(mut self, goal: f64) -> Self {
        self.goal_at_least = Some(goal);
        self
    }
    /// A baseline measured in the same run, in the same unit.
    pub fn baseline(mut self, what: impl Into<String>, value: f64) -> Self {
        self.baseline = Some((what.into(), value));
        self
    }
    /// A short remark for the row (another figure the test also measured).
    pub fn note(mut self, note: impl Into<String>) -> Self {
        self.note = note.into();
        self
    }
    /// Whether the value is within the asserted bounds (true without any).
    pub fn within_bounds(&self) -> bool {
        self.value.is_finite() && self.at_most.is_none_or(|b| self.value <= b) && self.at_least.is_none_or(|b| self.value >= b)
    }

    /// Records the figure, then asserts it against its bound: the README's
    /// bound is then the asserted one. Panics (fails the test) outside it.
    #[track_caller]
    pub fn check(self) {
        self.record();
        if let Some(why) = self.violation() {
            panic!("{why}");
        }
    }

    /// Why the figure is outside its bound, or `None` within it.
    pub fn violation(&self) -> Option<String> {
        (!self.within_bounds()).then(|| {
            format!(
                "{} ({}): {} {} is outside its bound{}{} ({})",
                self.key,
                self.what,
                self.value,
                self.unit,
                self.at_most.map(|b| format!(" <= {b}")).unwrap_or_default(),
                self.at_least.map(|b| format!(" >= {b}")).unwrap_or_default(),
                self.bound_why
            )
        })
    }

    /// Appends the figure to `$JOINTFREE_FIGURES` if it is set; a failure to
    /// write is reported on stderr and does not fail the measurement.
    pub fn record(&self) {
        let Some(path) = std::env::var_os("JOINTFREE_FIGURES") else { return };
        let line = self.to_json() + "\n";
        let written = std::fs::OpenOptions::new().create(true).append(true).open(&path).and_then(|mut f| f.write_all(line.as_bytes()));
        if let Err(e) = written {
            eprintln!("cannot record figure {} in {}: {e}", self.key, std::path::Path::new(&path).display());
        }
    }

    /// The JSON line (keys as `jointfree report` reads them).
    pub fn to_json(&self) -> String {
        let mut s = String::from("{");
        let mut field = |k: &str, v: String| {
            if s.len() > 1 {
                s.push(',');
            }
            s.push_str(&string(k));
            s.push(':');
            s.push_str(&v);
        };
        field("key", string(&self.key));
        field("value", number(self.value));
        field("what", string(&self.what));
        field("unit", string(&self.unit));
        field("digits", self.digits.to_string());
        if let Some((lo, hi)) = self.spread {
            field("spread", format!("[{},{}]", number(lo), number(hi)));
        }
        if let Some(b) = self.at_most {
            field("at_most", number(b));
        }
        if let Some(b) = self.at_least {
            field("at_least", number(b));
        }
        field("bound_why", string(&self.bound_why));
        if let Some(g) = self.goal_at_most {
            field("goal_at_most", number(g));
        }
        if let Some(g) = self.goal_at_least {
            field("goal_at_least", number(g));
        }
        if let Some((what, v)) = &self.baseline {
            field("baseline", format!("{{\"what\":{},\"value\":{}}}", string(what), number(*v)));
        }
        field("note", string(&self.note));
        field("test", string(&self.test));
        s.push('}');
        s
    }
}

/// A JSON number; NaN and infinities as `null`.
fn number(v: f64) -> String {
    if v.is_finite() {
        format!("{v:?}")
    } else {
        "null".into()
    }
}

/// A JSON string, escaped.
fn string(v: &str) -> String {
    let mut s = String::with_capacity(v.len() + 2);
    s.push('"');
    for c in v.chars() {
        match c {
            '"' => s.push_str("\\\""),
            '\\' => s.push_str("\\\\"),
            '\n' => s.push_str("\\n"),
            c if (c as u32) < 0x20 => s.push_str(&format!("\\u{:04x}", c as u32)),
            c => s.push(c),
        }
    }
    s.push('"');
    s
}

/// The noise draw a seeded test takes: `JOINTFREE_SEED` (unset or empty:
/// 0, the draw of a plain `cargo test`); `scripts/report --draws N` runs
/// the seeded tests (the files that call this) with 0 to N - 1, and the
/// report gives each figure's mean and range over them. For tests: a
/// value that is not a draw number panics, naming it (read as 0 it would
/// quietly measure draw 0 again and report it as another).
pub fn noise_draw() -> u64 {
    match std::env::var("JOINTFREE_SEED") {
        Err(std::env::VarError::NotPresent) => 0,
        Ok(v) if v.trim().is_empty() => 0,
        Ok(v) => v.trim().parse().unwrap_or_else(|_| panic!("JOINTFREE_SEED={v:?} is not a noise draw (0, 1, 2, ...)")),
        Err(e) => panic!("JOINTFREE_SEED: {e}"),
    }
}

/// Records every figure, then asserts each against its bound: one case
/// outside its bound does not keep the others out of the report. Panics
/// with every violation when any is outside.
#[track_caller]
pub fn check_all(figures: impl IntoIterator<Item = Figure>) {
    let figures: Vec<Figure> = figures.into_iter().collect();
    for f in &figures {
        f.record();
    }
    let violations: Vec<String> = figures.iter().filter_map(Figure::violation).collect();
    assert!(violations.is_empty(), "{}", violations.join("\n"));
}

#[cfg(test)]
mod tests {
    #[test]
    fn a_figure_is_one_json_line_with_its_test_and_nan_as_null() {
        let f = figure!("test.x", 1.5).what("a \"quoted\"\nthing").unit("x").at_most(2.0, "goal").spread(f64::NAN, 2.0);
        let j = f.to_json();
        assert!(!j.contains('\n'), "{j}");
        assert!(j.contains("\"what\":\"a \\\"quoted\\\"\\nthing\""), "{j}");
        assert!(j.contains("\"spread\":[null,2.0]"), "{j}");
        // libtest names the thread after the test.
        assert!(j.contains("figures/src/lib.rs a_figure_is_one_json_line_with_its_test_and_nan_as_null"), "{j}");
        assert!(f.within_bounds());
        assert!(!figure!("test.k", 2.5).at_most(2.0, "").within_bounds());
        assert!(!figure!("test.k", f64::NAN).within_bounds(), "NaN is never within bounds");
        assert!(!figure!("test.k", 0.5).at_least(1.0, "").within_bounds());
    }

    /// The tests that record point `JOINTFREE_FIGURES` at a file of their
    /// own while they run, one at a time: a workspace run that collects
    /// the README's figures (scripts/report) gets none of theirs. The
    /// variable is restored when the redirect drops, a panic included.
    struct Redirect {
        path: std::path::PathBuf,
        _variable: EnvVar,
        _one_at_a_time: std::sync::MutexGuard<'static, ()>,
    }

    static RECORDING: std::sync::Mutex<()> = std::sync::Mutex::new(());

    impl Redirect {
        fn new(name: &str) -> Self {
            // (A should_panic test poisons it; the redirect is still sound.)
            let lock = RECORDING.lock().unwrap_or_else(std::sync::PoisonError::into_inner);
            let path = std::env::temp_dir().join(format!("jointfree-figures-{name}-{}.jsonl", std::process::id()));
            let _ = std::fs::remove_file(&path);
            let variable = EnvVar::keep("JOINTFREE_FIGURES");
            variable.set(Some(path.as_os_str()));
            Self { path, _variable: variable, _one_at_a_time: lock }
        }
    }

    impl Drop for Redirect {
        fn drop(&mut self) {
            let _ = std::fs::remove_file(&self.path);
        }
    }

    /// An environment variable a test sets, restored as it was when the
    /// guard drops (a panic included).
    struct EnvVar {
        name: &'static str,
        before: Option<std::ffi::OsString>,
    }

    impl EnvVar {
        fn keep(name: &'static str) -> Self {
            Self { name, before: std::env::var_os(name) }
        }
        fn set(&self, value: Option<&std::ffi::OsStr>) {
            match value {
                Some(v) => std::env::set_var(self.name, v),
                None => std::env::remove_var(self.name),
            }
        }
    }

    impl Drop for EnvVar {
        fn drop(&mut self) {
            self.set(self.before.clone().as_deref());
        }
    }

    #[test]
    #[should_panic(expected = "outside its bound <= 1")]
    fn check_fails_outside_the_bound() {
        let _redirect = Redirect::new("check");
        figure!("test.k", 1.5).at_most(1.0, "goal").check();
    }

    /// Every figure is recorded before any is asserted, and the panic names
    /// each one outside its bound, not only the first.
    #[test]
    fn check_all_records_every_figure_then_names_every_violation() {
        let redirect = Redirect::new("check-all");
        let figs = vec![figure!("test.a", 1.5).at_most(1.0, "goal"), figure!("test.b", 0.5).at_most(1.0, "goal"), figure!("test.c", 3.0).at_most(2.0, "goal")];
        let r = std::panic::catch_unwind(|| super::check_all(figs));
        let text = std::fs::read_to_string(&redirect.path).expect("figures written");
        drop(redirect);
        // Only this test records meanwhile: exactly its three lines.
        assert_eq!(text.lines().count(), 3, "{text}");
        assert!(["\"test.a\"", "\"test.b\"", "\"test.c\""].iter().all(|k| text.contains(k)), "{text}");
        let msg = r.expect_err("two are outside").downcast::<String>().expect("a formatted message");
        assert!(msg.contains("test.a") && msg.contains("test.c") && !msg.contains("test.b"), "{msg}");
    }

    /// The draw is JOINTFREE_SEED's number, 0 when unset or empty, and a
    /// value that is no number stops the test instead of measuring draw 0
    /// again. (Only this test sets the variable: the others of this crate
    /// never read it.)
    #[test]
    fn the_noise_draw_is_the_seed_s_number_and_a_bad_seed_is_refused() {
        let seed = EnvVar::keep("JOINTFREE_SEED");
        let draw_with = |v: Option<&str>| {
            seed.set(v.map(std::ffi::OsStr::new));
            std::panic::catch_unwind(super::noise_draw).ok()
        };
        let got: Vec<Option<u64>> = [None, Some(""), Some("3"), Some(" 7 "), Some("x1"), Some("-1")].into_iter().map(draw_with).collect();
        drop(seed);
        assert_eq!(got, [Some(0), Some(0), Some(3), Some(7), None, None]);
    }
}
