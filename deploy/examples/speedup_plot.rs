//! The fleet's speed-up curve as a PNG: mission time of one robot over
//! mission time of `n`, against `n`, one line per scenario, beside the
//! ideal `n`.
//!
//! ```sh
//! deploy/scripts/fleet-table.sh OUT               # or ROWS=... for other rows
//! cargo run --release --example speedup_plot -- docs/speedup.png OUT [OUT ...]
//! ```
//!
//! Each OUT holds the runs `fleet-table.sh` writes,
//! `<scenario>-<robots>[-shared]-s<seed>-r<rep>/report.json`; a line is
//! drawn for every scenario (and start) with a one-robot row.

use std::collections::BTreeMap;
use std::path::PathBuf;

use anyhow::Context;
use bestshot::viz::{colors, Canvas};

/// (scenario with its starts, robots) -> mission times of its runs.
type Runs = BTreeMap<(String, usize), Vec<f64>>;

fn read(dirs: &[PathBuf]) -> anyhow::Result<Runs> {
    let mut runs = Runs::new();
    for dir in dirs {
        for entry in std::fs::read_dir(dir).with_context(|| format!("cannot read {}", dir.display()))? {
            let path = entry?.path();
            let report = path.join("report.json");
            let Some(name) = path.file_name().and_then(|n| n.to_str()).map(str::to_string) else { continue };
            if !report.is_file() {
                continue;
            }
            // <scenario>-<robots>[-shared]-s<seed>-r<rep>
            let Some((key, _)) = name.rsplit_once("-s") else { continue };
            let (key, shared) = match key.strip_suffix("-shared") {
                Some(k) => (k, true),
                None => (key, false),
            };
            let Some((scenario, robots)) = key.rsplit_once('-') else { continue };
            let Ok(robots) = robots.parse::<usize>() else { continue };
            let r: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&report)?)
                .with_context(|| format!("{} is not JSON", report.display()))?;
            let t = r["mission_time_s"].as_f64().with_context(|| format!("{}: no mission_time_s", report.display()))?;
            let label = if shared { format!("{scenario} shared") } else { scenario.to_string() };
            runs.entry((label, robots)).or_default().push(t);
        }
    }
    Ok(runs)
}

fn main() -> anyhow::Result<()> {
    let mut args = std::env::args().skip(1);
    let usage = "usage: speedup_plot OUT.png DIR [DIR ...]";
    let out = PathBuf::from(args.next().context(usage)?);
    let dirs: Vec<PathBuf> = args.map(PathBuf::from).collect();
    anyhow::ensure!(!dirs.is_empty(), "{usage}");
    let runs = read(&dirs)?;
    let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
    // Per scenario with a one-robot row: (robots, speed-up) in order.
    let mut curves: BTreeMap<String, Vec<(usize, f64)>> = BTreeMap::new();
    for ((label, robots), times) in &runs {
        let base = label.strip_suffix(" shared").unwrap_or(label);
        let one = runs.get(&(base.to_string(), 1)).or_else(|| runs.get(&(label.clone(), 1)));
        if let Some(one) = one {
            curves.entry(label.clone()).or_default().push((*robots, mean(one) / mean(times)));
        }
    }
    anyhow::ensure!(!curves.is_empty(), "no scenario with a one-robot run under {dirs:?}");
    let n_max = curves.values().flatten().map(|p| p.0).max().unwrap_or(1).max(2);
    let (w, h, left, bottom, top, right) = (720.0, 480.0, 70.0, 60.0, 50.0, 230.0);
    let mut c = Canvas::new(w as usize, h as usize, colors::WHITE);
    let x_of = |n: f64| left + (n - 1.0) / (n_max as f64 - 1.0) * (w - left - right);
    let y_max = n_max as f64;
    let y_of = |s: f64| h - bottom - (s / y_max) * (h - bottom - top);
    let grey = [200, 200, 200];
    for k in 1..=n_max {
        let (x, y) = (x_of(k as f64), y_of(k as f64));
        c.line(x, h - bottom, x, top, 1, grey);
        c.line(left, y, w - right, y, 1, grey);
        c.text(x as i64 - 5, (h - bottom + 10.0) as i64, &k.to_string(), 2, colors::BLACK);
        c.text(left as i64 - 30, y as i64 - 7, &k.to_string(), 2, colors::BLACK);
    }
    c.line(left, h - bottom, w - right, h - bottom, 2, colors::BLACK);
    c.line(left, h - bottom, left, top, 2, colors::BLACK);
    c.text(left as i64, 15, "SPEED-UP T(1)/T(N)", 2, colors::BLACK);
    c.text((w - right) as i64 - 170, (h - 25.0) as i64, "ROBOTS N", 2, colors::BLACK);
    // The ideal, dashed.
    for k in 0..40 {
        let (a, b) =
            (1.0 + (n_max as f64 - 1.0) * k as f64 / 40.0, 1.0 + (n_max as f64 - 1.0) * (k as f64 + 0.5) / 40.0);
        c.line(x_of(a), y_of(a), x_of(b), y_of(b), 2, [120, 120, 120]);
    }
    let palette: [[u8; 3]; 6] =
        [[31, 119, 180], [214, 39, 40], [44, 160, 44], [148, 103, 189], [255, 127, 14], [23, 190, 207]];
    let mut legend_y = top as i64;
    c.text((w - right + 15.0) as i64, legend_y, "IDEAL", 2, [120, 120, 120]);
    for (i, (label, points)) in curves.iter().enumerate() {
        let col = palette[i % palette.len()];
        for pair in points.windows(2) {
            let ((n0, s0), (n1, s1)) = (pair[0], pair[1]);
            c.line(x_of(n0 as f64), y_of(s0), x_of(n1 as f64), y_of(s1), 3, col);
        }
        for &(n, s) in points {
            c.disc(x_of(n as f64), y_of(s), 5.0, col);
        }
        legend_y += 24;
        c.text((w - right + 15.0) as i64, legend_y, label, 2, col);
        println!(
            "{label}: {}",
            points.iter().map(|(n, s)| format!("{n} robots {s:.2}x")).collect::<Vec<_>>().join(", ")
        );
    }
    c.save_png(&out)?;
    println!("wrote {}", out.display());
    Ok(())
}
