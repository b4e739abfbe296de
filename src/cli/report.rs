//! `jointfree report`: the README's figure tables, from the figures the
//! tests and `jointfree bench` recorded (`JOINTFREE_FIGURES`, one JSON line
//! each; `scripts/report` runs them all and then this).
//!
//! Figures with the same key (several noise draws of one test) are grouped:
//! their mean (a speed figure's median: a busy machine only ever slows a
//! run, so the mean follows its slowest runs), their range and whether
//! every draw held its bound. With
//! `--readme`, the tables between `<!-- report:NAME -->` and
//! `<!-- /report:NAME -->` are compared with the new ones and what moved is
//! printed; `--write` replaces them (atomically). Every row names the test
//! or command that measured it, the bound it is asserted at and the goal.

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use serde::Deserialize;

/// Arguments of `jointfree report`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Figure files (JSON lines written by the tests and `jointfree bench`
    /// with `JOINTFREE_FIGURES` set).
    #[arg(required = true)]
    figures: Vec<PathBuf>,
    /// The README whose marked tables are compared with the new ones.
    #[arg(long)]
    readme: Option<PathBuf>,
    /// Replace the README's marked tables with the new ones.
    #[arg(long, requires = "readme")]
    write: bool,
}

#[derive(Debug, Clone, Deserialize)]
struct Baseline {
    what: String,
    value: Option<f64>,
}

/// One recorded figure (jointfree-figures' JSON line).
#[derive(Debug, Clone, Deserialize)]
struct Record {
    key: String,
    value: Option<f64>,
    #[serde(default)]
    what: String,
    #[serde(default)]
    unit: String,
    #[serde(default = "three")]
    digits: usize,
    spread: Option<[Option<f64>; 2]>,
    at_most: Option<f64>,
    at_least: Option<f64>,
    #[serde(default)]
    bound_why: String,
    goal_at_most: Option<f64>,
    goal_at_least: Option<f64>,
    baseline: Option<Baseline>,
    #[serde(default)]
    note: String,
    #[serde(default)]
    test: String,
}

fn three() -> usize {
    3
}

impl Record {
    fn within_bounds(&self) -> bool {
        self.value.is_some_and(|v| v.is_finite() && self.at_most.is_none_or(|b| v <= b) && self.at_least.is_none_or(|b| v >= b))
    }
}

/// The records of one key: several runs of one measurement.
#[derive(Debug)]
struct Row {
    records: Vec<Record>,
    /// Where the key first appears in the figure files: a test's figures
    /// keep the order it measures them in.
    first: usize,
}

impl Row {
    fn last(&self) -> &Record {
        self.records.last().expect("a row has a record")
    }
    fn values(&self) -> Vec<f64> {
        self.records.iter().filter_map(|r| r.value).filter(|v| v.is_finite()).collect()
    }
    /// The figure over its runs: the mean, a speed figure's median.
    fn central(&self) -> Option<f64> {
        central(&self.last().key, self.values())
    }
    /// The range over runs, or the one run's own spread.
    fn range(&self) -> Option<(f64, f64)> {
        let v = self.values();
        if v.len() > 1 {
            let lo = v.iter().copied().fold(f64::INFINITY, f64::min);
            let hi = v.iter().copied().fold(f64::NEG_INFINITY, f64::max);
            return Some((lo, hi));
        }
        match self.last().spread {
            Some([Some(lo), Some(hi)]) => Some((lo, hi)),
            _ => None,
        }
    }
    fn all_within_bounds(&self) -> bool {
        self.records.iter().all(Record::within_bounds)
    }
    fn baseline_central(&self) -> Option<(String, f64)> {
        let b: Vec<f64> = self.records.iter().filter_map(|r| r.baseline.as_ref()?.value).filter(|v| v.is_finite()).collect();
        let what = self.last().baseline.as_ref()?.what.clone();
        Some((what, central(&self.last().key, b)?))
    }
}

/// The mean of `v`, or for a speed figure (`speed.*`) its median (of an
/// even count, the mean of the middle two); `None` when `v` is empty.
fn central(key: &str, mut v: Vec<f64>) -> Option<f64> {
    if v.is_empty() {
        return None;
    }
    if !key.starts_with("speed.") {
        return Some(v.iter().sum::<f64>() / v.len() as f64);
    }
    v.sort_by(f64::total_cmp);
    let n = v.len();
    Some(if n % 2 == 1 { v[n / 2] } else { 0.5 * (v[n / 2 - 1] + v[n / 2]) })
}

fn num(v: f64, digits: usize) -> String {
    if !v.is_finite() {
        return "n/a".into();
    }
    format!("{v:.digits$}")
}

/// "x" sticks to the number; other units stand apart.
fn with_unit(v: &str, unit: &str) -> String {
    match unit {
        "" => v.to_string(),
        "x" | "%" => format!("{v}{unit}"),
        u => format!("{v} {u}"),
    }
}

/// A table cell may not hold a bare `|`.
fn cell(s: &str) -> String {
    s.replace('|', "\\|")
}

fn read_records(paths: &[PathBuf]) -> Result<Vec<Record>> {
    let mut out = Vec::new();
    for p in paths {
        let text = std::fs::read_to_string(p).with_context(|| format!("reading the figures in {}", p.display()))?;
        for (k, line) in text.lines().enumerate().filter(|(_, l)| !l.trim().is_empty()) {
            let r: Record = serde_json::from_str(line).with_context(|| format!("{}: line {}: not a figure", p.display(), k + 1))?;
            out.push(r);
        }
    }
    if out.is_empty() {
        bail!("no figures in {}: run the tests with JOINTFREE_FIGURES set (scripts/report)", paths.iter().map(|p| p.display().to_string()).collect::<Vec<_>>().join(", "));
    }
    Ok(out)
}

/// The README's generated tables, each between its markers.
const TABLES: [&str; 4] = ["accuracy", "speed", "occlusion", "robustness"];

/// The pipeline's order of stages: a key's second part.
fn stage_rank(key: &str) -> usize {
    let stage = key.split('.').nth(1).unwrap_or("");
    ["render", "vision", "calib", "control", "servo", "loop"].iter().position(|s| *s == stage).unwrap_or(99)
}

/// Rows of one table (`accuracy`, `speed`), in pipeline order, then by key.
fn rows<'a>(by_key: &'a BTreeMap<String, Row>, table: &str) -> Vec<(&'a String, &'a Row)> {
    let prefix = format!("{table}.");
    let mut v: Vec<_> = by_key.iter().filter(|(k, _)| k.starts_with(&prefix)).collect();
    v.sort_by_key(|(k, r)| (stage_rank(k), r.last().test.clone(), r.first));
    v
}

/// The measured cell: mean (speed: median), range over runs, notes.
fn measured(row: &Row) -> String {
    let r = row.last();
    let mut s = with_unit(&num(row.central().unwrap_or(f64::NAN), r.digits), &r.unit);
    let n = row.values().len();
    if let Some((lo, hi)) = row.range() {
        let runs = if n > 1 { format!(", {n} runs") } else { String::new() };
        let _ = write!(s, " ({}-{}{runs})", num(lo, r.digits), num(hi, r.digits));
    } else if n > 1 {
        let _ = write!(s, " ({n} runs)");
    }
    let outside = row.records.iter().filter(|r| !r.within_bounds()).count();
    if outside > 0 && row.records.len() > 1 {
        let _ = write!(s, " **{outside} of {} runs outside the asserted bound: the test fails at those seeds**", row.records.len());
    } else if outside > 0 {
        s.push_str(" **outside its asserted bound: the test failed**");
    }
    if !r.note.is_empty() {
        let _ = write!(s, "; {}", r.note);
    }
    s
}

/// A bound at the figure's precision (one more decimal), trailing zeros
/// dropped: 0.1, not 0.1000.
fn short(v: f64, digits: usize) -> String {
    let s = num(v, digits + 1);
    if s.contains('.') {
        s.trim_end_matches('0').trim_end_matches('.').to_string()
    } else {
        s
    }
}

fn asserted(r: &Record) -> String {
    let d = r.digits;
    let b = match (r.at_least, r.at_most) {
        (Some(lo), Some(hi)) if (lo - hi).abs() < 1e-12 => format!("= {}", short(hi, d)),
        (Some(lo), Some(hi)) => format!("{} to {}", short(lo, d), short(hi, d)),
        (None, Some(hi)) => format!("≤ {}", short(hi, d)),
        (Some(lo), None) => format!("≥ {}", short(lo, d)),
        (None, None) => return "printed, not asserted".into(),
    };
    if r.bound_why.is_empty() {
        b
    } else {
        format!("{b}: {}", r.bound_why)
    }
}

fn goal(row: &Row) -> String {
    let r = row.last();
    let Some(m) = row.central() else { return String::new() };
    let (text, met) = match (r.goal_at_least, r.goal_at_most) {
        (_, Some(g)) => (format!("≤ {}", short(g, r.digits)), m <= g),
        (Some(g), None) => (format!("≥ {}", short(g, r.digits)), m >= g),
        (None, None) => return String::new(),
    };
    if met {
        format!("{text}: met")
    } else {
        format!("{text}: **missed**")
    }
}

fn key_comment(key: &str, row: &Row) -> String {
    format!("<!-- {key} = {} -->", row.central().map(|m| format!("{m:e}")).unwrap_or_else(|| "null".into()))
}

fn accuracy_table(by_key: &BTreeMap<String, Row>) -> String {
    let mut t = String::from("| figure | measured | asserted | goal | test |\n|---|---|---|---|---|\n");
    for (key, row) in rows(by_key, "accuracy") {
        let r = row.last();
        let _ = writeln!(t, "| {}{} | {} | {} | {} | `{}` |", cell(&r.what), key_comment(key, row), cell(&measured(row)), cell(&asserted(r)), goal(row), cell(&r.test));
    }
    t
}

/// Lower is better for times and errors, higher for rates.
fn against_baseline(unit: &str, v: f64, b: f64) -> String {
    match unit {
        "fps" | "Hz" if v / b >= 10.0 => format!("{:.0}x the baseline's rate", v / b),
        "fps" | "Hz" => format!("{:.2}x the baseline's rate", v / b),
        _ => format!("{:.1}x lower", b / v),
    }
}

fn speed_table(by_key: &BTreeMap<String, Row>) -> String {
    let mut t = String::from("| figure | measured | baseline in the same run | goal | command |\n|---|---|---|---|---|\n");
    for (key, row) in rows(by_key, "speed") {
        let r = row.last();
        let base = match (row.baseline_central(), row.central()) {
            // A slow baseline keeps two decimals where the figure has none.
            (Some((what, b)), Some(v)) => format!("{what}: {} ({})", with_unit(&num(b, if b.abs() < 10.0 { r.digits.max(2) } else { r.digits }), &r.unit), against_baseline(&r.unit, v, b)),
            _ => String::new(),
        };
        let _ = writeln!(t, "| {}{} | {} | {} | {} | {} |", cell(&r.what), key_comment(key, row), cell(&measured(row)), cell(&base), goal(row), cell(&r.test));
    }
    t
}

/// A table of cells: each figure's `what` is `ROW1|ROW2|COLUMN` (the
/// occlusion test's pattern, occlusion and prediction), its value a count.
fn grid_table(by_key: &BTreeMap<String, Row>, table: &str, heads: [&str; 2]) -> String {
    let mut columns: Vec<String> = Vec::new();
    // (row labels) -> column -> (key, figures)
    type Cells<'a> = Vec<((String, String), BTreeMap<String, (&'a String, &'a Row)>)>;
    let mut cells: Cells = Vec::new();
    let mut extra = Vec::new();
    for (key, row) in rows(by_key, table) {
        let parts: Vec<&str> = row.last().what.splitn(3, '|').collect();
        let [a, b, c] = parts[..] else {
            extra.push((key, row));
            continue;
        };
        if !columns.iter().any(|x| x == c) {
            columns.push(c.to_string());
        }
        let id = (a.to_string(), b.to_string());
        match cells.iter_mut().find(|(k, _)| *k == id) {
            Some((_, m)) => {
                m.insert(c.to_string(), (key, row));
            }
            None => cells.push((id, BTreeMap::from([(c.to_string(), (key, row))]))),
        }
    }
    let mut t = format!("| {} | {} |", heads[0], heads[1]);
    for c in &columns {
        let _ = write!(t, " {} | asserted |", cell(c));
    }
    t.push('\n');
    t.push_str(&"|---".repeat(2 + 2 * columns.len()));
    t.push_str("|\n");
    for ((a, b), m) in &cells {
        let _ = write!(t, "| {} | {} |", cell(a), cell(b));
        for c in &columns {
            match m.get(c) {
                Some((key, row)) => {
                    let _ = write!(t, " {}{} | {} |", cell(&measured(row)), key_comment(key, row), cell(&asserted(row.last())));
                }
                None => t.push_str(" | |"),
            }
        }
        t.push('\n');
    }
    for (key, row) in extra {
        let r = row.last();
        let _ = writeln!(t, "\n{}: {}{}, asserted {} (`{}`)", cell(&r.what), measured(row), key_comment(key, row), asserted(r), r.test);
    }
    t
}

/// The table of that name, in its layout.
fn table(by_key: &BTreeMap<String, Row>, name: &str) -> String {
    match name {
        "accuracy" => accuracy_table(by_key),
        "speed" => speed_table(by_key),
        "occlusion" => grid_table(by_key, name, ["pattern", "occlusion"]),
        _ => grid_table(by_key, name, ["damage", "cases"]), // robustness
    }
}

/// The old figures of a marked block: key -> its figure, from the row comments.
fn old_values(block: &str) -> BTreeMap<String, Option<f64>> {
    let mut m = BTreeMap::new();
    for part in block.split("<!-- ").skip(1) {
        let Some((inner, _)) = part.split_once(" -->") else { continue };
        let Some((k, v)) = inner.split_once(" = ") else { continue };
        m.insert(k.trim().to_string(), v.trim().parse::<f64>().ok());
    }
    m
}

/// (start of the block's content, its end) between the markers.
fn block_span(text: &str, name: &str) -> Option<(usize, usize)> {
    let open = format!("<!-- report:{name} -->");
    let close = format!("<!-- /report:{name} -->");
    let a = text.find(&open)? + open.len();
    let b = a + text[a..].find(&close)?;
    Some((a, b))
}

fn print_moves(name: &str, old: &BTreeMap<String, Option<f64>>, by_key: &BTreeMap<String, Row>) {
    let new: BTreeMap<&String, Option<f64>> = rows(by_key, name).into_iter().map(|(k, r)| (k, r.central())).collect();
    let mut lines = Vec::new();
    for (k, v) in &new {
        match (old.get(*k), v) {
            (None, _) => lines.push(format!("  new   {k}: {}", v.map(|x| format!("{x:.4}")).unwrap_or_else(|| "n/a".into()))),
            (Some(Some(o)), Some(n)) if *o == 0.0 || *n == 0.0 => {
                if o != n {
                    lines.push(format!("  moved {k}: {o:.4} -> {n:.4}"));
                }
            }
            (Some(Some(o)), Some(n)) => {
                let rel = (n / o - 1.0) * 100.0;
                if rel.abs() >= 0.05 {
                    lines.push(format!("  moved {k}: {o:.4} -> {n:.4} ({rel:+.1} %)"));
                }
            }
            (Some(_), _) => lines.push(format!("  moved {k}: -> {}", v.map(|x| format!("{x:.4}")).unwrap_or_else(|| "n/a".into()))),
        }
    }
    for k in old.keys().filter(|k| !new.contains_key(k)) {
        lines.push(format!("  gone  {k} (no test recorded it this time)"));
    }
    if lines.is_empty() {
        eprintln!("{name}: nothing moved");
    } else {
        eprintln!("{name}: what moved against the README:");
        for l in lines {
            eprintln!("{l}");
        }
    }
}

fn write_atomically(path: &Path, text: &str) -> Result<()> {
    let dir = path.parent().filter(|p| !p.as_os_str().is_empty()).unwrap_or(Path::new("."));
    let tmp = dir.join(format!(".{}.tmp", path.file_name().and_then(|n| n.to_str()).unwrap_or("report")));
    std::fs::write(&tmp, text).with_context(|| format!("writing {}", tmp.display()))?;
    std::fs::rename(&tmp, path).with_context(|| format!("replacing {}", path.display()))
}

pub fn run(args: Args) -> Result<()> {
    let records = read_records(&args.figures)?;
    let mut by_key: BTreeMap<String, Row> = BTreeMap::new();
    for (first, r) in records.into_iter().enumerate() {
        by_key.entry(r.key.clone()).or_insert_with(|| Row { records: Vec::new(), first }).records.push(r);
    }
    // Keys of no table (the figures crate's own tests) are left out.
    by_key.retain(|k, _| TABLES.iter().any(|t| k.starts_with(&format!("{t}."))));
    let tables: Vec<(&str, String)> = TABLES.iter().map(|&name| (name, table(&by_key, name))).collect();
    let failed: Vec<&String> = by_key.iter().filter(|(_, r)| !r.all_within_bounds()).map(|(k, _)| k).collect();
    if !failed.is_empty() {
        eprintln!("outside their asserted bounds (their tests failed): {}", failed.iter().map(|k| k.as_str()).collect::<Vec<_>>().join(", "));
    }
    let Some(readme) = &args.readme else {
        for (name, t) in &tables {
            println!("<!-- report:{name} -->\n{t}<!-- /report:{name} -->\n");
        }
        return Ok(());
    };
    let mut text = std::fs::read_to_string(readme).with_context(|| format!("reading {}", readme.display()))?;
    for (name, t) in &tables {
        let Some((a, b)) = block_span(&text, name) else {
            let msg = format!("{}: no `<!-- report:{name} -->` ... `<!-- /report:{name} -->` block for the {name} table", readme.display());
            if args.write {
                bail!("{msg}: nothing written");
            }
            eprintln!("{msg}");
            continue;
        };
        print_moves(name, &old_values(&text[a..b]), &by_key);
        if args.write {
            text.replace_range(a..b, &format!("\n{t}"));
        }
    }
    if args.write {
        write_atomically(readme, &text)?;
        eprintln!("wrote the tables into {}", readme.display());
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rec(key: &str, v: f64) -> Record {
        serde_json::from_str(&format!(r#"{{"key":"{key}","value":{v},"what":"w","unit":"x","digits":2,"at_most":1.2,"bound_why":"goal","goal_at_most":1.1,"test":"t.rs a"}}"#)).expect("record")
    }

    #[test]
    fn runs_of_one_key_give_their_mean_and_range_and_a_missed_goal_shows() {
        let row = Row { records: vec![rec("accuracy.vision.a", 1.0), rec("accuracy.vision.a", 1.2)], first: 0 };
        assert!((row.central().expect("mean") - 1.1).abs() < 1e-12);
        // A speed figure's runs give their median: a slow run moves it less.
        let speed = |v: &[f64]| Row { records: v.iter().map(|&x| rec("speed.vision.a", x)).collect(), first: 0 }.central();
        assert_eq!(speed(&[1.0, 3.0, 1.2]), Some(1.2));
        assert!((speed(&[1.0, 9.0, 1.2, 1.4]).expect("median") - 1.3).abs() < 1e-12);
        assert_eq!(row.range(), Some((1.0, 1.2)));
        assert_eq!(measured(&row), "1.10x (1.00-1.20, 2 runs)");
        let row = Row { records: vec![rec("accuracy.vision.a", 1.15)], first: 0 };
        assert_eq!(goal(&row), "≤ 1.1: **missed**");
        let row = Row { records: vec![rec("accuracy.vision.a", 1.3)], first: 0 };
        assert!(measured(&row).contains("outside its asserted bound"));
    }

    #[test]
    fn the_old_figures_are_read_back_from_the_row_comments() {
        let mut by_key = BTreeMap::new();
        by_key.insert("accuracy.vision.a".to_string(), Row { records: vec![rec("accuracy.vision.a", 1.07)], first: 1 });
        by_key.insert("accuracy.render.b".to_string(), Row { records: vec![rec("accuracy.render.b", 0.5)], first: 0 });
        let t = accuracy_table(&by_key);
        // Pipeline order: render before vision.
        assert!(t.find("render.b").expect("b") < t.find("vision.a").expect("a"), "{t}");
        let old = old_values(&t);
        assert_eq!(old.get("accuracy.vision.a"), Some(&Some(1.07)));
        assert_eq!(old.get("accuracy.render.b"), Some(&Some(0.5)));
        let text = format!("intro\n<!-- report:accuracy -->\n{t}<!-- /report:accuracy -->\nrest");
        let (a, b) = block_span(&text, "accuracy").expect("span");
        assert_eq!(&text[a..b], format!("\n{t}"));
    }

    #[test]
    fn a_bad_line_names_its_file_and_line() {
        let dir = tempfile::tempdir().expect("tempdir");
        let p = dir.path().join("f.jsonl");
        std::fs::write(&p, "{\"key\":\"a\",\"value\":1}\nnot json\n").expect("write");
        let e = read_records(&[p]).expect_err("bad line").to_string();
        assert!(e.contains("f.jsonl: line 2"), "{e}");
    }
}
