//! `cogswarm sweep`, `cogswarm report` and `cogswarm replay` end to end, on a small world: a
//! sweep killed half-way resumes without redoing complete trials and gives the same report as an
//! uninterrupted one; shards run apart and merged give the same report; the figures are valid
//! SVG and PNG; report.md's numbers are those recomputed from trials.csv; bad sweep files are
//! refused with the file and the key; replay.html loads and draws in headless Chromium.

use std::collections::BTreeMap;
use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use tests::{binary, cogswarm, temp_dir};

/// A small world where robots find goals and some starve within a few hundred ticks.
const SCENARIO: &str = r#"
name = "tiny"
seed = 7
steps = 900

[arena]
width = 5.0
height = 5.0
walls = [[-2.5, 0.5, -0.8, 0.5]]
landmark_ring = { count = 12, radius = 4.0 }

[[goal]]
type = 1
x = -1.6
y = -1.6

[[goal]]
type = 2
x = 1.6
y = -1.2

[[goal]]
type = 3
x = 0.5
y = 1.6

[[robots]]
count = 10

[body]
alpha = 0.005
"#;

/// 2 arms x 2 populations x 3 trials.
const SWEEP: &str = r#"
name = "small"
base = "tiny.toml"
trials = 3
steps = 900
trajectory_every = 10

[crossed]
imitation.enabled = [false, true]
robots = [10, 20]
"#;

/// Writes the scenario and a sweep file into `dir`; returns the sweep file's path.
fn write_sweep(dir: &Path, text: &str) -> PathBuf {
    std::fs::write(dir.join("tiny.toml"), SCENARIO).unwrap();
    let path = dir.join("small.toml");
    std::fs::write(&path, text).unwrap();
    path
}

fn run_ok(args: &[&str]) -> String {
    let out = cogswarm(args);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "cogswarm {args:?} failed: {stderr}");
    assert!(!stderr.contains("panicked"), "{stderr}");
    String::from_utf8_lossy(&out.stdout).into_owned()
}

/// The files a report consists of, name -> bytes (figures included).
fn report_files(dir: &Path) -> BTreeMap<String, Vec<u8>> {
    let mut out = BTreeMap::new();
    for name in ["report.md", "report.json", "trials.csv", "robots.csv"] {
        out.insert(name.to_string(), std::fs::read(dir.join(name)).unwrap());
    }
    for entry in std::fs::read_dir(dir.join("figures")).unwrap() {
        let path = entry.unwrap().path();
        let name = format!("figures/{}", path.file_name().unwrap().to_string_lossy());
        out.insert(name, std::fs::read(&path).unwrap());
    }
    out
}

fn assert_same_report(a: &Path, b: &Path) {
    let (fa, fb) = (report_files(a), report_files(b));
    assert_eq!(
        fa.keys().collect::<Vec<_>>(),
        fb.keys().collect::<Vec<_>>(),
        "the same files"
    );
    for (name, bytes) in &fa {
        assert!(
            bytes == &fb[name],
            "{name} differs between {} and {}",
            a.display(),
            b.display()
        );
    }
}

/// Every trial-<k> directory under DIR/trials, with the mtime of its summary.json.
fn complete_trials(dir: &Path) -> BTreeMap<String, std::time::SystemTime> {
    let mut out = BTreeMap::new();
    let Ok(conditions) = std::fs::read_dir(dir.join("trials")) else {
        return out;
    };
    for c in conditions {
        let c = c.unwrap().path();
        for t in std::fs::read_dir(&c).unwrap() {
            let t = t.unwrap().path();
            let name = t.file_name().unwrap().to_string_lossy().into_owned();
            if name.starts_with("trial-") {
                let mtime = std::fs::metadata(t.join("summary.json"))
                    .unwrap()
                    .modified()
                    .unwrap();
                let key = format!("{}/{name}", c.file_name().unwrap().to_string_lossy());
                out.insert(key, mtime);
            }
        }
    }
    out
}

/// Parses "sweep NAME: R trials run, C already complete, S left to other shards; ...".
fn counts(stdout: &str) -> (usize, usize, usize) {
    let line = stdout
        .lines()
        .find(|l| l.starts_with("sweep "))
        .unwrap_or_else(|| panic!("no sweep line in {stdout}"));
    let number = |after: &str| -> usize {
        let head = line.split(after).next().unwrap();
        head.rsplit([' ', ',', ':', ';'])
            .find(|w| !w.is_empty())
            .unwrap()
            .parse()
            .unwrap()
    };
    (
        number(" trials run"),
        number(" already complete"),
        number(" left to other shards"),
    )
}

#[test]
fn a_killed_sweep_resumes_and_gives_the_same_report_as_an_uninterrupted_one() {
    let tmp = temp_dir();
    // Slower trials than the other tests (longer lives), so that the kill lands mid-way.
    let slow = SWEEP.replace("steps = 900", "steps = 2500") + "\n[set]\n\"body.alpha\" = 0.002\n";
    let sweep = write_sweep(tmp.path(), &slow);
    let sweep_s = sweep.to_str().unwrap();
    let full = tmp.path().join("full");
    let out = run_ok(&[
        "sweep",
        sweep_s,
        "--jobs",
        "2",
        "--out",
        full.to_str().unwrap(),
    ]);
    assert_eq!(counts(&out), (12, 0, 0), "{out}");

    // The same sweep, one trial at a time, killed (SIGKILL) once two trials are done.
    let resumed = tmp.path().join("resumed");
    let mut child = Command::new(binary("cogswarm"))
        .args([
            "sweep",
            sweep_s,
            "--jobs",
            "1",
            "--out",
            resumed.to_str().unwrap(),
        ])
        .env("COGSWARM_LOG", "info")
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let stderr = BufReader::new(child.stderr.take().unwrap());
    for line in stderr.lines() {
        if line.unwrap().contains("trial 2/12 done") {
            break;
        }
    }
    child.kill().unwrap();
    child.wait().unwrap();
    let before = complete_trials(&resumed);
    assert!(
        (2..12).contains(&before.len()),
        "the kill should land mid-way: {} trials complete",
        before.len()
    );
    assert!(!resumed.join("report.md").exists());

    let out = run_ok(&[
        "sweep",
        sweep_s,
        "--jobs",
        "1",
        "--out",
        resumed.to_str().unwrap(),
    ]);
    assert_eq!(counts(&out), (12 - before.len(), before.len(), 0), "{out}");
    let after = complete_trials(&resumed);
    assert_eq!(after.len(), 12);
    for (trial, mtime) in &before {
        assert_eq!(&after[trial], mtime, "{trial} was run again");
    }
    // No temporary directory is left behind.
    for c in std::fs::read_dir(resumed.join("trials")).unwrap() {
        for t in std::fs::read_dir(c.unwrap().path()).unwrap() {
            let name = t.unwrap().file_name().to_string_lossy().into_owned();
            assert!(name.starts_with("trial-"), "left over: {name}");
        }
    }
    assert_same_report(&full, &resumed);

    // A third run does nothing and reports the same.
    let out = run_ok(&["sweep", sweep_s, "--out", resumed.to_str().unwrap()]);
    assert_eq!(counts(&out), (0, 12, 0), "{out}");
    assert_same_report(&full, &resumed);
}

#[test]
fn shards_run_apart_and_merged_give_the_same_report_as_one_run() {
    let tmp = temp_dir();
    let sweep = write_sweep(tmp.path(), SWEEP);
    let sweep_s = sweep.to_str().unwrap();
    let one = tmp.path().join("one");
    run_ok(&["sweep", sweep_s, "--out", one.to_str().unwrap()]);
    let (a, b) = (tmp.path().join("a"), tmp.path().join("b"));
    let out = run_ok(&[
        "sweep",
        sweep_s,
        "--shard",
        "1/2",
        "--out",
        a.to_str().unwrap(),
    ]);
    assert_eq!(counts(&out), (6, 0, 6), "{out}");
    assert!(out.contains("cogswarm report"), "{out}");
    assert!(!a.join("report.md").exists(), "a shard writes no report");
    let out = run_ok(&[
        "sweep",
        sweep_s,
        "--shard",
        "2/2",
        "--out",
        b.to_str().unwrap(),
    ]);
    assert_eq!(counts(&out), (6, 0, 6), "{out}");
    // A report on one shard alone says what is missing.
    run_ok(&["report", a.to_str().unwrap()]);
    let md = std::fs::read_to_string(a.join("report.md")).unwrap();
    assert!(md.contains("Incomplete sweep") && md.contains("6 planned trials are missing"));
    // Bring shard 2's trials to shard 1's directory, as from another machine.
    let (sa, sb) = (complete_trials(&a), complete_trials(&b));
    assert!(
        sa.keys().all(|k| !sb.contains_key(k)),
        "shards are disjoint"
    );
    for key in sb.keys() {
        let (from, to) = (b.join("trials").join(key), a.join("trials").join(key));
        std::fs::create_dir_all(&to).unwrap();
        copy_dir(&from, &to);
    }
    run_ok(&["report", a.to_str().unwrap()]);
    assert_same_report(&one, &a);
}

fn copy_dir(from: &Path, to: &Path) {
    for entry in std::fs::read_dir(from).unwrap() {
        let path = entry.unwrap().path();
        let target = to.join(path.file_name().unwrap());
        if path.is_dir() {
            std::fs::create_dir_all(&target).unwrap();
            copy_dir(&path, &target);
        } else {
            std::fs::copy(&path, &target).unwrap();
        }
    }
}

/// A finished small sweep in a temporary directory.
fn small_sweep() -> (tempfile::TempDir, PathBuf) {
    let tmp = temp_dir();
    let sweep = write_sweep(tmp.path(), SWEEP);
    let out = tmp.path().join("out");
    run_ok(&[
        "sweep",
        sweep.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]);
    (tmp, out)
}

#[test]
fn figures_exist_and_are_valid_svg_and_png() {
    let (_tmp, out) = small_sweep();
    for name in [
        "survival",
        "km-lifetime",
        "km-all-goals",
        "imitation-over-time",
        "cognitive-maps",
        "gradient",
        "trajectories",
    ] {
        let svg_path = out.join("figures").join(format!("{name}.svg"));
        let svg = std::fs::read_to_string(&svg_path)
            .unwrap_or_else(|e| panic!("{}: {e}", svg_path.display()));
        let doc = roxmltree::Document::parse(&svg)
            .unwrap_or_else(|e| panic!("{}: not XML: {e}", svg_path.display()));
        assert_eq!(doc.root_element().tag_name().name(), "svg", "{name}");
        assert!(
            doc.descendants().filter(|n| n.is_element()).count() > 20,
            "{name}.svg draws something"
        );
        assert!(
            doc.descendants().any(|n| n.tag_name().name() == "text"),
            "{name}.svg has text"
        );

        let png_path = out.join("figures").join(format!("{name}.png"));
        let bytes = std::fs::read(&png_path).unwrap();
        assert_eq!(&bytes[..8], b"\x89PNG\r\n\x1a\n", "{name}.png magic");
        let decoder = png::Decoder::new(std::io::Cursor::new(bytes));
        let mut reader = decoder.read_info().unwrap();
        let mut buf = vec![0; reader.output_buffer_size().unwrap()];
        let info = reader.next_frame(&mut buf).unwrap();
        assert!(info.width >= 400 && info.height >= 300, "{name}.png size");
        let pixels = &buf[..info.buffer_size()];
        let dark = pixels
            .chunks(3)
            .filter(|p| p.iter().all(|&c| c < 100))
            .count();
        let coloured = pixels
            .chunks(3)
            .filter(|p| p.iter().max().unwrap() - p.iter().min().unwrap() > 60)
            .count();
        assert!(dark > 500, "{name}.png has dark ink (axes, text): {dark}");
        assert!(coloured > 200, "{name}.png has coloured ink: {coloured}");
    }
    let md = std::fs::read_to_string(out.join("report.md")).unwrap();
    assert!(md.contains("![Survival by population and condition](figures/survival.svg)"));
}

/// Student's t 0.975 quantiles by degrees of freedom (textbook table).
fn t975(df: usize) -> f64 {
    [
        f64::NAN,
        12.706205,
        4.302653,
        3.182446,
        2.776445,
        2.570582,
        2.446912,
        2.364624,
        2.306004,
        2.262157,
    ][df]
}

struct Row {
    condition: String,
    survival: f64,
    survivors: u64,
    robots: u64,
}

fn read_trials_csv(path: &Path) -> Vec<Row> {
    let text = std::fs::read_to_string(path).unwrap();
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    let col = |name: &str| header.iter().position(|h| *h == name).unwrap();
    let (c, s, v, r) = (
        col("condition"),
        col("survival_rate"),
        col("survivors"),
        col("robots"),
    );
    lines
        .map(|l| {
            let f: Vec<&str> = l.split(',').collect();
            Row {
                condition: f[c].to_string(),
                survival: f[s].parse().unwrap(),
                survivors: f[v].parse().unwrap(),
                robots: f[r].parse().unwrap(),
            }
        })
        .collect()
}

/// The cells of the markdown table row whose first cell is `first`, in the section `section`.
fn table_row(md: &str, section: &str, first: &str) -> Vec<String> {
    let body = md
        .split(section)
        .nth(1)
        .unwrap_or_else(|| panic!("no {section}"));
    let line = body
        .lines()
        .find(|l| l.starts_with(&format!("| {first} |")))
        .unwrap_or_else(|| panic!("no row {first} in {section}"));
    line.trim_matches('|')
        .split(" | ")
        .map(|s| s.trim().to_string())
        .collect()
}

/// Exact two-sided Mann-Whitney p by enumerating every split (small samples only).
fn brute_mw(x: &[f64], y: &[f64]) -> (f64, f64) {
    let all: Vec<f64> = x.iter().chain(y).copied().collect();
    let n = all.len();
    let rank = |v: f64| {
        let below = all.iter().filter(|&&w| w < v).count() as f64;
        let equal = all.iter().filter(|&&w| w == v).count() as f64;
        below + (equal + 1.0) / 2.0
    };
    let ranks: Vec<f64> = all.iter().map(|&v| rank(v)).collect();
    let k = y.len();
    let observed: f64 = ranks[x.len()..].iter().sum();
    let u = observed - (k * (k + 1)) as f64 / 2.0;
    let mean = k as f64 * (n as f64 + 1.0) / 2.0;
    let (mut tail, mut all_splits) = (0u32, 0u32);
    for mask in 0u32..(1 << n) {
        if mask.count_ones() as usize != k {
            continue;
        }
        let s: f64 = (0..n)
            .filter(|i| mask & (1 << i) != 0)
            .map(|i| ranks[i])
            .sum();
        all_splits += 1;
        if (s - mean).abs() >= (observed - mean).abs() - 1e-9 {
            tail += 1;
        }
    }
    (u, f64::from(tail) / f64::from(all_splits))
}

/// Two-sided Fisher exact p of [[a, b], [c, d]] (sum of the tables no more likely).
fn brute_fisher(a: u64, b: u64, c: u64, d: u64) -> f64 {
    let lnf = |n: u64| (1..=n).map(|i| (i as f64).ln()).sum::<f64>();
    let (r1, r2, c1) = (a + b, c + d, a + c);
    let n = r1 + r2;
    let lp = |x: u64| {
        lnf(r1) + lnf(r2) + lnf(c1) + lnf(n - c1)
            - lnf(n)
            - lnf(x)
            - lnf(r1 - x)
            - lnf(c1 - x)
            - lnf(r2 + x - c1)
    };
    let observed = lp(a);
    (c1.saturating_sub(r2)..=r1.min(c1))
        .map(lp)
        .filter(|&l| l <= observed + 1e-7)
        .map(f64::exp)
        .sum::<f64>()
        .min(1.0)
}

fn fmt_p(p: f64) -> String {
    if p >= 1e-4 {
        format!("{p:.4}")
    } else {
        format!("{p:.2e}")
    }
}

#[test]
fn report_numbers_are_those_recomputed_from_trials_csv() {
    let (_tmp, out) = small_sweep();
    let rows = read_trials_csv(&out.join("trials.csv"));
    assert_eq!(rows.len(), 12);
    let md = std::fs::read_to_string(out.join("report.md")).unwrap();
    let mut by: BTreeMap<String, Vec<&Row>> = BTreeMap::new();
    for r in &rows {
        by.entry(r.condition.clone()).or_default().push(r);
    }
    assert_eq!(by.len(), 4);
    for (condition, trials) in &by {
        let x: Vec<f64> = trials.iter().map(|r| r.survival).collect();
        let n = x.len();
        let mean = x.iter().sum::<f64>() / n as f64;
        let sd = (x.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (n - 1) as f64).sqrt();
        let half = t975(n - 1) * sd / (n as f64).sqrt();
        let row = table_row(&md, "## Conditions", condition);
        assert_eq!(row[1], n.to_string(), "{condition}: trials");
        assert_eq!(
            row[2],
            format!("{:.2} %", 100.0 * mean),
            "{condition}: mean"
        );
        assert_eq!(
            row[3],
            format!(
                "[{:.2}, {:.2}]",
                100.0 * (mean - half),
                100.0 * (mean + half)
            ),
            "{condition}: CI"
        );
        let survivors: u64 = trials.iter().map(|r| r.survivors).sum();
        let robots: u64 = trials.iter().map(|r| r.robots).sum();
        assert_eq!(
            row[4],
            format!("{survivors} / {robots}"),
            "{condition}: pooled counts"
        );
    }
    // Per population: Mann-Whitney U and exact p on per-trial survival, Fisher on pooled counts.
    for robots in [10, 20] {
        let off = &by[&format!("imitation.enabled=false+robots={robots}")];
        let on = &by[&format!("imitation.enabled=true+robots={robots}")];
        let x: Vec<f64> = off.iter().map(|r| r.survival).collect();
        let y: Vec<f64> = on.iter().map(|r| r.survival).collect();
        let (u, p) = brute_mw(&x, &y);
        let row = table_row(&md, "## Comparisons by cell", &format!("robots = {robots}"));
        let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
        assert_eq!(row[2], format!("{:+.2}", 100.0 * (mean(&y) - mean(&x))));
        assert_eq!(row[4], format!("{u}"), "U");
        assert_eq!(row[5], format!("{} (exact)", fmt_p(p)), "Mann-Whitney p");
        let delta = 2.0 * u / (x.len() * y.len()) as f64 - 1.0;
        assert_eq!(row[6], format!("{delta:+.3}"), "Cliff's delta");
        let count = |rs: &[&Row]| {
            let s: u64 = rs.iter().map(|r| r.survivors).sum();
            let n: u64 = rs.iter().map(|r| r.robots).sum();
            (s, n - s)
        };
        let ((s1, d1), (s0, d0)) = (count(on), count(off));
        assert_eq!(row[7], fmt_p(brute_fisher(s1, d1, s0, d0)), "Fisher p");
    }
    // The headline pools the populations, trial by trial.
    let pooled = |arm: bool| -> Vec<f64> {
        rows.iter()
            .filter(|r| {
                r.condition
                    .starts_with(&format!("imitation.enabled={arm}+"))
            })
            .map(|r| r.survival)
            .collect()
    };
    let (x, y) = (pooled(false), pooled(true));
    let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
    let ci = |v: &[f64]| {
        let m = mean(v);
        let sd = (v.iter().map(|a| (a - m).powi(2)).sum::<f64>() / (v.len() - 1) as f64).sqrt();
        let half = t975(v.len() - 1) * sd / (v.len() as f64).sqrt();
        format!(
            "{:.2} % [{:.2}, {:.2}]",
            100.0 * m,
            100.0 * (m - half),
            100.0 * (m + half)
        )
    };
    let row = table_row(
        &md,
        "## The paper and this reproduction",
        "survival (mean of trials, 95 % CI)",
    );
    assert_eq!(row[1], "45.66 %");
    assert_eq!(row[2], "60.64 %");
    assert_eq!(row[3], ci(&x));
    assert_eq!(row[4], ci(&y));
    let (u, p) = brute_mw(&x, &y);
    let row = table_row(
        &md,
        "## The paper and this reproduction",
        "survival, percentage points",
    );
    assert_eq!(row[2], format!("{u}"));
    assert_eq!(row[3], format!("{} (exact)", fmt_p(p)));
}

/// Runs `cogswarm sweep FILE` on `text` and returns its stderr, checking that it failed.
fn refused(dir: &Path, name: &str, text: &str) -> String {
    let path = dir.join(name);
    std::fs::write(&path, text).unwrap();
    let out = cogswarm(&[
        "sweep",
        path.to_str().unwrap(),
        "--out",
        dir.join(format!("{name}.out")).to_str().unwrap(),
    ]);
    let stderr = String::from_utf8_lossy(&out.stderr).into_owned();
    assert!(!out.status.success(), "{name}: accepted a bad sweep file");
    assert!(!stderr.contains("panicked"), "{name}: {stderr}");
    assert!(
        stderr.contains(name),
        "{name}: the message names the file: {stderr}"
    );
    assert!(
        !dir.join(format!("{name}.out")).join("trials").exists(),
        "{name}: nothing ran"
    );
    stderr
}

#[test]
fn bad_sweep_files_exit_non_zero_naming_the_file_and_the_key() {
    let tmp = temp_dir();
    std::fs::write(tmp.path().join("tiny.toml"), SCENARIO).unwrap();
    let head = "name = \"bad\"\nbase = \"tiny.toml\"\nsteps = 50\ntrials = 1\n";
    let cases: [(&str, &str, &[&str]); 8] = [
        (
            "unknown-key.toml",
            "[crossed]\n\"imitation.etaa\" = [0.1]\n",
            &["imitation.etaa", "unknown field"],
        ),
        (
            "out-of-range.toml",
            "[one_at_a_time]\n\"imitation.eta\" = [0.01, 3.0]\n",
            &["imitation.eta = 3", "imitation.eta"],
        ),
        (
            "bad-enum.toml",
            "[crossed]\n\"imitation.who\" = [\"everyone\"]\n",
            &["imitation.who", "everyone"],
        ),
        (
            "not-a-list.toml",
            "[crossed]\nrobots = 20\n",
            &["crossed.robots", "list"],
        ),
        (
            "wrong-type.toml",
            "[crossed]\n\"body.alpha\" = [\"fast\"]\n",
            &["body.alpha"],
        ),
        ("unknown-field.toml", "repeats = 3\n", &["repeats"]),
        (
            "bad-index.toml",
            "[crossed]\n\"goal[9].x\" = [1.0]\n",
            &["goal[9].x"],
        ),
        (
            "set-key.toml",
            "[set]\n\"brain.vigilanc\" = 0.9\n",
            &["brain.vigilanc"],
        ),
    ];
    for (name, body, expect) in cases {
        let stderr = refused(tmp.path(), name, &format!("{head}{body}"));
        for e in expect {
            assert!(stderr.contains(e), "{name}: should mention {e:?}: {stderr}");
        }
    }
    let stderr = refused(
        tmp.path(),
        "missing-base.toml",
        "name = \"bad\"\nbase = \"nowhere.toml\"\n",
    );
    assert!(stderr.contains("nowhere.toml"), "{stderr}");
    let out = cogswarm(&["sweep", "--shard", "3/2", "--out", "unused"]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("shard"));
}

/// Loads `page` in headless Chromium and returns the DOM after its scripts ran.
fn chromium_dom(page: &Path, fragment: &str) -> String {
    let chromium = Path::new("/usr/bin/chromium");
    assert!(
        chromium.exists(),
        "/usr/bin/chromium is missing: run the tests with scripts/test, which installs it"
    );
    let profile = temp_dir();
    let url = format!(
        "file://{}{fragment}",
        page.canonicalize().unwrap().display()
    );
    let out = Command::new(chromium)
        .args([
            "--headless",
            "--no-sandbox",
            "--disable-gpu",
            "--disable-background-networking",
            "--no-first-run",
            &format!("--user-data-dir={}", profile.path().display()),
            "--virtual-time-budget=3000",
            "--dump-dom",
            &url,
        ])
        .output()
        .expect("chromium starts");
    assert!(
        out.status.success(),
        "chromium failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stdout).into_owned()
}

/// The page's status line.
fn status(dom: &str) -> String {
    let start = dom.find("<div id=\"status\"").expect("a status element");
    let end = dom[start..].find("</div>").unwrap();
    dom[start..start + end].to_string()
}

#[test]
fn replay_html_is_self_contained_and_draws_in_headless_chromium() {
    let (_tmp, out) = small_sweep();
    let page = out.join("replay.html");
    let html = std::fs::read_to_string(&page).unwrap();
    for banned in ["http://", "https://", "<script src", "<link"] {
        assert!(
            !html.contains(banned),
            "replay.html loads nothing: {banned}"
        );
    }
    let s = status(&chromium_dom(&page, ""));
    assert!(s.contains("data-state=\"ready\""), "{s}");
    assert!(
        s.contains("20 robots"),
        "the showcase is the largest population: {s}"
    );
    let s = status(&chromium_dom(&page, "#select=3&frame=40"));
    assert!(s.contains("data-state=\"ready\""), "{s}");
    assert!(s.contains("frame 41 of 90"), "{s}");
    assert!(s.contains("picked robot 3, map of"), "{s}");
    let inked: usize = s
        .split("; ")
        .find_map(|p| p.strip_suffix(" pixels drawn"))
        .and_then(|n| n.parse().ok())
        .unwrap_or_else(|| panic!("{s}"));
    assert!(inked > 20_000, "the canvas is drawn: {s}");

    // `cogswarm replay` on a plain run directory.
    let run = out.parent().unwrap().join("run");
    run_ok(&[
        "run",
        "--engine",
        "inproc",
        "--quiet",
        "--robots",
        "6",
        "--steps",
        "300",
        "--trajectory-every",
        "5",
        "--dump-maps",
        "--out",
        run.to_str().unwrap(),
    ]);
    let printed = run_ok(&["replay", run.to_str().unwrap()]);
    assert!(printed.trim_end().ends_with("replay.html"), "{printed}");
    let s = status(&chromium_dom(&run.join("replay.html"), "#select=0"));
    assert!(
        s.contains("data-state=\"ready\"") && s.contains("6 robots"),
        "{s}"
    );
    assert!(s.contains("picked robot 0, map of"), "{s}");
    // Without trajectories, a clear error.
    let bare = out.parent().unwrap().join("bare");
    run_ok(&[
        "run",
        "--engine",
        "inproc",
        "--quiet",
        "--robots",
        "3",
        "--steps",
        "50",
        "--out",
        bare.to_str().unwrap(),
    ]);
    let failed = cogswarm(&["replay", bare.to_str().unwrap()]);
    assert!(!failed.status.success());
    assert!(String::from_utf8_lossy(&failed.stderr).contains("--trajectory-every"));
}

#[test]
fn a_sweep_on_the_process_engine_gives_the_in_process_results() {
    let tmp = temp_dir();
    let small = SWEEP
        .replace("trials = 3", "trials = 2")
        .replace("steps = 900", "steps = 300")
        .replace("robots = [10, 20]", "robots = [4]");
    let sweep = write_sweep(tmp.path(), &small);
    let (inproc, process) = (tmp.path().join("inproc"), tmp.path().join("process"));
    for (engine, dir) in [("inproc", &inproc), ("process", &process)] {
        let out = run_ok(&[
            "sweep",
            sweep.to_str().unwrap(),
            "--engine",
            engine,
            "--out",
            dir.to_str().unwrap(),
        ]);
        assert_eq!(counts(&out), (4, 0, 0), "{out}");
    }
    let without_engine = |dir: &Path| -> Vec<String> {
        let text = std::fs::read_to_string(dir.join("trials.csv")).unwrap();
        let header: Vec<&str> = text.lines().next().unwrap().split(',').collect();
        let engine = header.iter().position(|h| *h == "engine").unwrap();
        text.lines()
            .map(|l| {
                let mut f: Vec<&str> = l.split(',').collect();
                f.remove(engine);
                f.join(",")
            })
            .collect()
    };
    assert_eq!(without_engine(&inproc), without_engine(&process));
    assert_eq!(
        std::fs::read(inproc.join("robots.csv")).unwrap(),
        std::fs::read(process.join("robots.csv")).unwrap()
    );
    assert!(std::fs::read_to_string(process.join("trials.csv"))
        .unwrap()
        .contains(",process,"));
}

/// The value of `key` in the first line of `text` that holds `key` (`#SBATCH --array=0-7`,
/// `completions: 4`).
fn example_value<'a>(text: &'a str, key: &str) -> &'a str {
    let line = text
        .lines()
        .find(|l| l.contains(key))
        .unwrap_or_else(|| panic!("no {key} in the example"));
    line.split(key).nth(1).unwrap().trim()
}

/// Runs one `cogswarm sweep` process per shard, all at once and into one directory, the shard
/// chosen by each process's environment only, as a cluster's job array runs them.
fn run_job_array(sweep: &Path, out: &Path, extra: &[&str], envs: Vec<Vec<(&str, String)>>) {
    let children: Vec<_> = envs
        .into_iter()
        .map(|env| {
            Command::new(binary("cogswarm"))
                .args(["sweep", sweep.to_str().unwrap(), "--quiet", "--out"])
                .arg(out)
                .args(extra)
                .envs(env)
                .env("COGSWARM_LOG", "warn")
                .stderr(Stdio::piped())
                .spawn()
                .unwrap()
        })
        .collect();
    for child in children {
        let output = child.wait_with_output().unwrap();
        let stderr = String::from_utf8_lossy(&output.stderr);
        assert!(output.status.success(), "a shard failed: {stderr}");
    }
}

#[test]
fn slurm_and_kubernetes_job_arrays_laid_out_as_the_examples_merge_into_the_same_report() {
    let examples = Path::new(env!("CARGO_MANIFEST_DIR")).join("../examples");
    let tmp = temp_dir();
    let sweep = write_sweep(tmp.path(), SWEEP);
    let one = tmp.path().join("one");
    run_ok(&[
        "sweep",
        sweep.to_str().unwrap(),
        "--out",
        one.to_str().unwrap(),
    ]);

    // Slurm: the tasks of `#SBATCH --array=A-B`, with the variables Slurm sets for each.
    let sbatch = std::fs::read_to_string(examples.join("slurm/sweep.sbatch")).unwrap();
    assert!(sbatch.contains("cogswarm sweep") && !sbatch.contains("--shard "));
    let (a, b) = example_value(&sbatch, "#SBATCH --array=")
        .split_once('-')
        .unwrap();
    let (min, max): (usize, usize) = (a.parse().unwrap(), b.parse().unwrap());
    let slurm = tmp.path().join("slurm");
    let tasks = (min..=max)
        .map(|id| {
            vec![
                ("SLURM_ARRAY_TASK_ID", id.to_string()),
                ("SLURM_ARRAY_TASK_MIN", min.to_string()),
                ("SLURM_ARRAY_TASK_MAX", max.to_string()),
                ("SLURM_ARRAY_TASK_COUNT", (max - min + 1).to_string()),
            ]
        })
        .collect();
    run_job_array(&sweep, &slurm, &[], tasks);
    assert!(
        !slurm.join("report.md").exists(),
        "a shard writes no report"
    );
    run_ok(&["report", slurm.to_str().unwrap()]);
    assert_same_report(&one, &slurm);

    // Kubernetes: an Indexed Job's pods, JOB_COMPLETION_INDEX 0..completions, the count given.
    let job = std::fs::read_to_string(examples.join("kubernetes/sweep-job.yaml")).unwrap();
    assert!(job.contains("completionMode: Indexed"));
    let completions: usize = example_value(&job, "completions:").parse().unwrap();
    let count_arg = job
        .lines()
        .skip_while(|l| l.trim() != "- --shard-count")
        .nth(1)
        .unwrap()
        .trim()
        .trim_start_matches("- ")
        .trim_matches('"')
        .to_string();
    assert_eq!(
        count_arg,
        completions.to_string(),
        "--shard-count = completions"
    );
    let k8s = tmp.path().join("k8s");
    let pods = (0..completions)
        .map(|i| vec![("JOB_COMPLETION_INDEX", i.to_string())])
        .collect();
    run_job_array(&sweep, &k8s, &["--shard-count", &count_arg], pods);
    run_ok(&["report", k8s.to_str().unwrap()]);
    assert_same_report(&one, &k8s);

    // Without the count, an Indexed Job's pod says what is missing.
    let out = Command::new(binary("cogswarm"))
        .args(["sweep", sweep.to_str().unwrap(), "--out"])
        .arg(tmp.path().join("unused"))
        .env("JOB_COMPLETION_INDEX", "0")
        .output()
        .unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("--shard-count"));
}

#[test]
fn discovery_shares_by_the_papers_ticks_are_those_counted_from_robots_csv() {
    let (_tmp, out) = small_sweep();
    let text = std::fs::read_to_string(out.join("robots.csv")).unwrap();
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    let col = |name: &str| header.iter().position(|h| *h == name).unwrap();
    let (condition, all_goals_at) = (col("condition"), col("all_goals_at"));
    // Per condition: robots, found all by 505, by 1683, found all at all.
    let mut by: BTreeMap<String, [usize; 4]> = BTreeMap::new();
    for line in lines {
        let f: Vec<&str> = line.split(',').collect();
        let n = by.entry(f[condition].to_string()).or_default();
        n[0] += 1;
        if let Ok(t) = f[all_goals_at].parse::<u64>() {
            n[1] += usize::from(t <= 505);
            n[2] += usize::from(t <= 1683);
            n[3] += 1;
        }
    }
    assert_eq!(by.len(), 4);
    let md = std::fs::read_to_string(out.join("report.md")).unwrap();
    let all = md
        .split("## Discovery, robot by robot")
        .nth(1)
        .expect("the discovery section");
    for (c, [robots, by505, by1683, found]) in &by {
        let row = table_row(all, "All robots:", c);
        assert_eq!(row[1], robots.to_string(), "{c}: robots");
        assert!(
            row[3].ends_with(&format!("({by505} / {robots})")),
            "{c}: {row:?}"
        );
        assert!(
            row[4].ends_with(&format!("({by1683} / {robots})")),
            "{c}: {row:?}"
        );
        let row = table_row(all, "Robots that found all goal types:", c);
        assert_eq!(row[1], found.to_string(), "{c}: robots that found all");
        assert!(
            row[4].ends_with(&format!("({by1683} / {found})")),
            "{c}: {row:?}"
        );
    }
    let json: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("report.json")).unwrap()).unwrap();
    let d = &json["conditions"][0]["discovery"]["all_robots"];
    assert_eq!(d["found_all_by"][1]["tick"], 1683);
    assert_eq!(d["all_goals"].as_array().unwrap().len(), 3);
}

/// A trial whose results cannot be written (here a file-size limit, as a full disk would be)
/// fails alone: the sweep goes on with the others, puts what could be written in place with a
/// `failure.json` naming each file that failed, lists the failed trials in `failures.json`, and
/// ends non-zero naming them; the same command then runs the failed trials again, and only them.
#[test]
fn a_sweep_trial_that_cannot_be_written_is_reported_and_the_others_go_on() {
    let dir = temp_dir();
    // Trial 0 of each condition is a detailed one: its trajectories (every tick, 10 robots,
    // 300 ticks: about 100 KB) pass the limit, every file of trial 1 fits.
    let sweep = write_sweep(
        dir.path(),
        r#"
name = "small"
base = "tiny.toml"
trials = 2
steps = 300
trajectory_every = 1

[crossed]
imitation.enabled = [false, true]
"#,
    );
    let out = dir.path().join("out");
    let script = format!(
        "ulimit -f {LIMIT_KB}; exec {} sweep {} --engine inproc --jobs 2 --out {}",
        binary("cogswarm").display(),
        sweep.display(),
        out.display()
    );
    let run = Command::new("bash")
        .args(["-c", &script])
        .env("COGSWARM_LOG", "error")
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&run.stderr);
    assert_eq!(run.status.code(), Some(1), "{stderr}");
    assert!(!stderr.contains("panicked"), "{stderr}");
    assert!(stderr.contains("2 of 4 trials failed"), "{stderr}");
    let conditions = ["imitation.enabled=false", "imitation.enabled=true"];
    for condition in conditions {
        let trials = out.join("trials").join(condition);
        // The other trial's results are there, complete.
        let summary = tests::read_json(&trials.join("trial-1/summary.json"));
        assert_eq!(summary["complete"], true);
        assert!(!trials.join("trial-1/failure.json").exists());
        // The failed one is named, with what could not be written, and kept what could be.
        assert!(stderr.contains(&format!("{condition}/trial-0")), "{stderr}");
        let failure = tests::read_json(&trials.join("trial-0/failure.json"));
        let unwritten = failure["unwritten"].as_array().unwrap();
        assert!(
            unwritten.iter().any(|f| f["path"]
                .as_str()
                .unwrap()
                .ends_with("trial-0/trajectories.csv")
                && f["reason"].as_str().unwrap().contains("File too large")),
            "{failure}"
        );
        assert!(trials.join("trial-0/scenario.toml").exists());
    }
    let failures = tests::read_json(&out.join("failures.json"));
    assert_eq!(failures["schema"], "cogswarm.sweep-failures/1");
    let failed: Vec<(String, u64)> = failures["failed"]
        .as_array()
        .unwrap()
        .iter()
        .map(|f| {
            (
                f["condition"].as_str().unwrap().to_string(),
                f["trial"].as_u64().unwrap(),
            )
        })
        .collect();
    assert_eq!(
        failed,
        conditions
            .iter()
            .map(|c| (c.to_string(), 0))
            .collect::<Vec<_>>()
    );
    assert_eq!(tests::temporary_files(&out), Vec::<PathBuf>::new());

    // Without the limit, the same command runs the two failed trials, and only them.
    let stdout = run_ok(&[
        "sweep",
        sweep.to_str().unwrap(),
        "--engine",
        "inproc",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(
        stdout.contains("2 trials run, 0 failed, 2 already complete"),
        "{stdout}"
    );
    assert!(!out.join("failures.json").exists());
    for condition in conditions {
        let trial = out.join("trials").join(condition).join("trial-0");
        assert!(!trial.join("failure.json").exists());
        assert_eq!(
            tests::read_json(&trial.join("summary.json"))["complete"],
            true
        );
    }
}

/// The file-size limit of the test above (KiB): above every file of a plain trial and the plan,
/// below a detailed trial's trajectories.
const LIMIT_KB: u64 = 40;

/// The maps' shape comes from the dumped maps of every detailed trial: the place cells and
/// transitions the report gives per arm (survivors) are those of robots.csv, the mean over
/// trials of the mean over each trial's survivors.
#[test]
fn the_maps_shape_section_reads_every_dumped_map() {
    let tmp = temp_dir();
    let sweep = write_sweep(
        tmp.path(),
        &SWEEP.replace("trials = 3", "trials = 3\ndetail_trials = [0, 1, 2]"),
    );
    let out = tmp.path().join("out");
    run_ok(&[
        "sweep",
        sweep.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]);
    let text = std::fs::read_to_string(out.join("robots.csv")).unwrap();
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    let col = |name: &str| header.iter().position(|h| *h == name).unwrap();
    let (condition, trial, fate, cells, transitions) = (
        col("condition"),
        col("trial"),
        col("fate"),
        col("place_cells"),
        col("transition_cells"),
    );
    // Per imitation arm (pooled over populations), per trial: survivors' cells and transitions.
    let mut per_trial: BTreeMap<(bool, String, String), Vec<(f64, f64)>> = BTreeMap::new();
    for line in lines {
        let f: Vec<&str> = line.split(',').collect();
        if f[fate] != "survived" {
            continue;
        }
        let on = f[condition].contains("imitation.enabled=true");
        per_trial
            .entry((on, f[condition].to_string(), f[trial].to_string()))
            .or_default()
            .push((f[cells].parse().unwrap(), f[transitions].parse().unwrap()));
    }
    let json: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("map-shape.json")).unwrap()).unwrap();
    assert_eq!(json["trials_with_maps"], 12);
    let pooled = &json["pooled"][0];
    assert_eq!(pooled["robots"], "survivors");
    for (a, on) in [(0, false), (1, true)] {
        let trials: Vec<&Vec<(f64, f64)>> = per_trial
            .iter()
            .filter(|((o, _, _), _)| *o == on)
            .map(|(_, v)| v)
            .collect();
        let mean = |pick: fn(&(f64, f64)) -> f64| {
            trials
                .iter()
                .map(|v| v.iter().map(pick).sum::<f64>() / v.len() as f64)
                .sum::<f64>()
                / trials.len() as f64
        };
        let arm = &pooled["arms"][a];
        let measure = |name: &str| {
            arm["measures"]
                .as_array()
                .unwrap()
                .iter()
                .find(|m| m[0] == name)
                .unwrap()[1]["mean"]
                .as_f64()
                .unwrap()
        };
        assert!(
            (measure("place cells") - mean(|p| p.0)).abs() < 1e-9,
            "arm {a}"
        );
        assert!(
            (measure("transitions") - mean(|p| p.1)).abs() < 1e-9,
            "arm {a}"
        );
        assert!(measure("planned path, transitions") > 0.0);
    }
    let md = std::fs::read_to_string(out.join("report.md")).unwrap();
    assert!(md.contains("## The maps' shape (the paper's section V)"));
    assert!(out.join("figures/map-shape.svg").exists());
}

/// Section VI from `sweeps/section-vi.toml`'s own scenario, small: two arena sizes, alone and
/// beside one leader, three trials of 600 ticks. Each arm's counts of reactive robots that found
/// their first goal and both are those of robots.csv; the ratio figure is drawn; re-running the
/// sweep resumes (nothing left to run).
#[test]
fn section_vi_reports_first_and_second_goal_and_the_ratio_from_the_sweep_files() {
    let tmp = temp_dir();
    let scenarios = Path::new(env!("CARGO_MANIFEST_DIR")).join("../scenarios/section-vi.toml");
    let sweep = tmp.path().join("vi.toml");
    std::fs::write(
        &sweep,
        format!(
            "name = \"vi\"\nbase = \"{}\"\ntrials = 3\nsteps = 600\ncontrast = \"robots[1].count\"\n\
             detail_trials = [0]\ntrajectory_every = 5\n[crossed]\n\"arena.scale\" = [0.25, 0.5]\n\
             \"robots[1].count\" = [0, 1]\n",
            scenarios.display()
        ),
    )
    .unwrap();
    let out = tmp.path().join("out");
    let args = [
        "sweep",
        sweep.to_str().unwrap(),
        "--engine",
        "inproc",
        "--out",
        out.to_str().unwrap(),
    ];
    run_ok(&args);
    let again = run_ok(&args);
    assert_eq!(counts(&again).0, 0, "a re-run resumes: {again}");
    let text = std::fs::read_to_string(out.join("robots.csv")).unwrap();
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    let col = |name: &str| header.iter().position(|h| *h == name).unwrap();
    let (condition, kind, all_goals_at) = (col("condition"), col("kind"), col("all_goals_at"));
    let firsts: Vec<usize> = header
        .iter()
        .enumerate()
        .filter(|(_, h)| h.starts_with("discovered_at_"))
        .map(|(i, _)| i)
        .collect();
    assert_eq!(firsts.len(), 2, "{header:?}");
    let mut by: BTreeMap<String, [usize; 3]> = BTreeMap::new();
    for line in lines {
        let f: Vec<&str> = line.split(',').collect();
        if f[kind] != "reactive" {
            continue;
        }
        let n = by.entry(f[condition].to_string()).or_default();
        n[0] += 1;
        n[1] += usize::from(firsts.iter().any(|&i| !f[i].is_empty()));
        n[2] += usize::from(!f[all_goals_at].is_empty());
    }
    assert_eq!(by.len(), 4);
    let json: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("section-vi.json")).unwrap()).unwrap();
    let cells = json["cells"].as_array().unwrap();
    assert_eq!(cells.len(), 2);
    let mut seen = 0;
    for cell in cells {
        let arms = cell["arms"].as_array().unwrap();
        assert_eq!(arms.len(), 2);
        assert_eq!(
            (arms[0]["leaders"].as_u64(), arms[1]["leaders"].as_u64()),
            (Some(0), Some(1))
        );
        assert!(arms[0]["ratio_both"].is_null() && arms[1]["ratio_both"].is_object());
        assert!(arms[1]["leaders_did"].is_object() && arms[0]["leaders_did"].is_null());
        for (c, [n, first, both]) in &by {
            let scale = if cell["arena_width"] == 2.5 {
                "0.25"
            } else {
                "0.5"
            };
            let count = if c.ends_with("count=0") { 0 } else { 1 };
            if c.contains(&format!("arena.scale={scale}")) {
                let arm = &arms[count];
                assert_eq!(arm["trials"].as_u64(), Some(*n as u64), "{c}");
                assert_eq!(arm["found_first"].as_u64(), Some(*first as u64), "{c}");
                assert_eq!(arm["found_both"].as_u64(), Some(*both as u64), "{c}");
                seen += 1;
            }
        }
    }
    assert_eq!(seen, 4);
    let md = std::fs::read_to_string(out.join("report.md")).unwrap();
    assert!(md.contains("## Section VI: the reactive robot, alone and beside leaders"));
    assert!(md.contains("### What the leaders do"));
    let svg = std::fs::read_to_string(out.join("figures/section-vi-ratio.svg")).unwrap();
    assert!(roxmltree::Document::parse(&svg).is_ok());
}
