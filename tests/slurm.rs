//! `swatch submit` on a real one-node Slurm started by the test (munged, slurmctld and slurmd
//! on localhost, `swatch::slurm::cluster`): 30 captures and a bad one through array jobs, one
//! running task cancelled, another requeued, the node drained and resumed; every capture ends
//! with exactly one package equal to `swatch process`'s, one journal line per version, the
//! inbox untouched and nothing left in staging. Skips with a message where Slurm, munge or
//! root are missing. Every daemon started is stopped by the cluster's Drop, also on failure.

use std::collections::{BTreeMap, BTreeSet};
use std::fs;
use std::path::{Path, PathBuf};
use std::process::Output;
use std::time::{Duration, Instant};

use serde_json::Value;
use swatch::slurm::cluster::{self, LocalCluster};

use crate::util::{scratch, tree_hash as tree};

fn bin() -> &'static str {
    env!("CARGO_BIN_EXE_swatch")
}

fn sample() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/sample_capture")
}

fn put_capture(dst: &Path) {
    fs::create_dir_all(dst).unwrap();
    for f in ["exemplar.exr", "probe.exr", "mask.png", "capture.toml"] {
        fs::copy(sample().join(f), dst.join(f)).unwrap();
    }
}

/// material.json without its timings (every `*_ms` key).
fn without_timings(mut v: Value) -> Value {
    fn strip(v: &mut Value) {
        match v {
            Value::Object(m) => {
                m.retain(|k, _| !k.ends_with("_ms"));
                m.values_mut().for_each(strip);
            }
            Value::Array(a) => a.iter_mut().for_each(strip),
            _ => {}
        }
    }
    strip(&mut v);
    v
}

fn material(dir: &Path) -> Value {
    let p = dir.join("material.json");
    without_timings(serde_json::from_str(&fs::read_to_string(&p).unwrap_or_else(|e| panic!("{}: {e}", p.display()))).unwrap())
}

/// squeue's `task -> state` for `job` (empty once the job left the queue).
fn tasks(cl: &LocalCluster, job: &str) -> BTreeMap<String, String> {
    let out = cl.client("squeue", &["-h", "-r", "-j", job, "-o", "%i|%T"]).unwrap_or_default();
    out.lines().filter_map(|l| l.split_once('|')).map(|(a, b)| (a.to_string(), b.to_string())).collect()
}

fn wait_for(what: &str, cl: &LocalCluster, timeout: Duration, mut cond: impl FnMut() -> bool) {
    let t = Instant::now();
    while !cond() {
        assert!(t.elapsed() < timeout, "timed out waiting for {what}\n{}", cl.log_tail());
        std::thread::sleep(Duration::from_millis(50));
    }
}

fn journal_lines(outbox: &Path) -> Vec<Value> {
    let mut v = Vec::new();
    for f in fs::read_dir(outbox.join("journal.d")).map(|d| d.flatten().map(|e| e.path()).collect::<Vec<_>>()).unwrap_or_default() {
        v.extend(fs::read_to_string(f).unwrap().lines().map(|l| serde_json::from_str::<Value>(l).expect("journal line is JSON")));
    }
    v
}

fn submit(cl: &LocalCluster, config: &Path) -> (Output, String) {
    let o = cl.command(bin()).args(["submit", "--config"]).arg(config).args(["--max-parallel", "2", "--", "--time=00:10:00"]).output().unwrap();
    assert!(o.status.success(), "swatch submit: {}", String::from_utf8_lossy(&o.stderr));
    let job = String::from_utf8_lossy(&o.stdout).trim().to_string();
    (o, job)
}

#[test]
fn thirty_captures_through_slurm_survive_cancel_requeue_and_drain() {
    if let Some(why) = cluster::unavailable() {
        eprintln!("skipped: {why}");
        return;
    }
    let root = scratch("slurm_thirty");
    let cl = LocalCluster::start(&std::env::temp_dir().join(format!("swatch-slurm-{}", std::process::id())), 2).expect("local Slurm");
    let (inbox, outbox) = (root.join("inbox"), root.join("outbox"));
    let names: Vec<String> = (0..30).map(|i| format!("cap{i:02}")).collect();
    // Thirty different captures: the sample with its exemplar 1 % brighter each, so a task
    // that processed another task's capture would show in the comparison below.
    let exemplar = swatch::io::read_radiance(&sample().join("exemplar.exr")).unwrap();
    for (i, n) in names.iter().enumerate() {
        put_capture(&inbox.join(n));
        let mut img = exemplar.clone();
        let k = 1.0 + 0.01 * i as f32;
        img.pixels.iter_mut().for_each(|p| p.iter_mut().for_each(|c| *c *= k));
        swatch::io::write_exr(&inbox.join(n).join("exemplar.exr"), &img).unwrap();
    }
    // A capture that fails for its own reasons: error.json, never retried.
    put_capture(&inbox.join("typo"));
    fs::write(inbox.join("typo/capture.toml"), "[exemplar]\nroi = \"mask.png\"\n\n[probe]\nkidn = \"equirect\"\n").unwrap();
    let config = root.join("station.toml");
    fs::write(&config, format!("inbox = {:?}\noutbox = {:?}\nsettle_ms = 200\nspeed = \"fast\"\n", inbox.display().to_string(), outbox.display().to_string())).unwrap();
    std::thread::sleep(Duration::from_millis(300));
    let before = tree(&inbox);

    let t0 = Instant::now();
    let phase = |what: &str| eprintln!("slurm test: {what} at {:.1} s", t0.elapsed().as_secs_f64());
    let (_, job) = submit(&cl, &config);
    assert!(job.parse::<u64>().is_ok(), "submit prints the job id: {job:?}");
    // Re-running submits nothing: every capture is queued.
    let (o, again) = submit(&cl, &config);
    assert!(again.is_empty(), "nothing resubmitted while queued: {}", String::from_utf8_lossy(&o.stderr));

    // Cancel the first task seen running, requeue the next one.
    let mut running = String::new();
    wait_for("a running task", &cl, Duration::from_secs(60), || {
        running = tasks(&cl, &job).into_iter().find(|(_, s)| s == "RUNNING").map(|(t, _)| t).unwrap_or_default();
        !running.is_empty()
    });
    let cancelled = running.clone();
    cl.client("scancel", &[&cancelled]).unwrap();
    phase("cancelled");
    let mut requeued = String::new();
    wait_for("another running task", &cl, Duration::from_secs(60), || {
        requeued = tasks(&cl, &job).into_iter().find(|(t, s)| s == "RUNNING" && *t != cancelled).map(|(t, _)| t).unwrap_or_default();
        !requeued.is_empty()
    });
    cl.client("scontrol", &["requeue", &requeued]).unwrap();
    // A requeued task waits out a begin time (about two minutes); an administrator would
    // release it like this, once it is pending again.
    let reason = |cl: &LocalCluster| cl.client("squeue", &["-h", "-j", &requeued, "-o", "%T|%r"]).unwrap_or_default();
    wait_for("the requeued task to wait for its begin time", &cl, Duration::from_secs(60), || reason(&cl).contains("BeginTime"));
    wait_for("the requeued task to be released", &cl, Duration::from_secs(60), || {
        let _ = cl.client("scontrol", &["update", &format!("JobId={requeued}"), "StartTime=now"]);
        !reason(&cl).contains("BeginTime")
    });

    phase("requeued");
    // Drain: running tasks end, none starts; resume: the rest runs.
    cl.client("scontrol", &["update", &format!("NodeName={}", cl.node), "State=DRAIN", "Reason=swatch-test"]).unwrap();
    wait_for("the drained node to run nothing", &cl, Duration::from_secs(120), || !tasks(&cl, &job).values().any(|s| s == "RUNNING" || s == "COMPLETING"));
    std::thread::sleep(Duration::from_secs(2));
    let while_drained = tasks(&cl, &job);
    assert!(!while_drained.values().any(|s| s == "RUNNING"), "a task started on a drained node: {while_drained:?}");
    cl.client("scontrol", &["update", &format!("NodeName={}", cl.node), "State=RESUME"]).unwrap();
    phase("resumed");
    wait_for("the array job to finish", &cl, Duration::from_secs(300), || tasks(&cl, &job).values().all(|s| s != "PENDING" && s != "RUNNING" && s != "COMPLETING"));

    phase("array job finished");
    // The cancelled capture (unless it had finished first) is neither done nor queued: resubmitted.
    let done: BTreeSet<String> = journal_lines(&outbox).iter().filter(|e| e["state"] == "done" || e["state"] == "failed").map(|e| e["capture"].as_str().unwrap().to_string()).collect();
    let missing: Vec<&String> = names.iter().filter(|n| !done.contains(*n)).collect();
    assert!(missing.len() <= 1, "only the cancelled task's capture may be missing: {missing:?}");
    let (o, job2) = submit(&cl, &config);
    let stderr = String::from_utf8_lossy(&o.stderr).into_owned();
    assert!(stderr.contains(&format!("submitted {} capture versions", missing.len())), "{stderr}");
    if !missing.is_empty() {
        wait_for("the resubmitted job", &cl, Duration::from_secs(120), || tasks(&cl, &job2).values().all(|s| s != "PENDING" && s != "RUNNING" && s != "COMPLETING"));
    }
    let (o, job3) = submit(&cl, &config);
    assert!(job3.is_empty(), "nothing left to submit: {}", String::from_utf8_lossy(&o.stderr));

    // Exactly one done line per version, one failed line for the bad capture.
    let lines = journal_lines(&outbox);
    for n in &names {
        let d = lines.iter().filter(|e| e["capture"] == n.as_str() && e["state"] == "done").count();
        assert_eq!(d, 1, "{n}: done lines {d}: {lines:?}");
        assert!(outbox.join(n).join("material.json").is_file() && !outbox.join(n).join("error.json").exists(), "{n}: one package");
    }
    assert_eq!(lines.iter().filter(|e| e["capture"] == "typo" && e["state"] == "failed").count(), 1, "the bad capture failed once, not retried");
    assert!(outbox.join("typo/error.json").is_file());
    // The requeued task's capture was redone by the task's second run or had finished before.
    assert_eq!(fs::read_dir(outbox.join(".claims")).unwrap().count(), 0, "no claim left");
    for e in fs::read_dir(&outbox).unwrap().flatten() {
        let n = e.file_name().to_string_lossy().into_owned();
        assert!(!n.contains(".staging-") && !n.contains(".old-"), "left in the outbox: {n}");
    }
    assert_eq!(tree(&inbox), before, "the inbox is untouched");
    // swatch status shows the Slurm part; nothing is queued any more.
    let s = cl.command(bin()).arg("status").arg(&outbox).output().unwrap();
    let status = String::from_utf8_lossy(&s.stdout);
    assert!(s.status.success() && status.contains("--- slurm ---") && status.contains("queued: 0, running: 0"), "{status}");

    phase("checked");
    // The same captures through local `swatch process`: the same material.json.
    let local = root.join("local");
    for chunk in names.chunks(2) {
        let kids: Vec<_> = chunk
            .iter()
            .map(|n| std::process::Command::new(bin()).arg("process").arg(inbox.join(n)).arg("--out").arg(&local).args(["--speed", "fast"]).spawn().unwrap())
            .collect();
        for mut k in kids {
            assert!(k.wait().unwrap().success());
        }
    }
    for n in &names {
        let (s, l) = (material(&outbox.join(n)), material(&local.join(n)));
        assert!(s == l, "{n}: Slurm package differs from swatch process:\n{s}\n{l}");
        let files = |d: &Path| fs::read_dir(d).unwrap().flatten().map(|e| e.file_name()).collect::<BTreeSet<_>>();
        assert_eq!(files(&outbox.join(n)), files(&local.join(n)), "{n}: same files");
    }
    phase("compared with swatch process");
    eprintln!("cancelled {cancelled}, requeued {requeued}, resubmitted {}", missing.len());

    // The daemon with the Slurm executor: captures dropped now go to Slurm, the old ones are
    // not submitted again, --once returns when they are journalled.
    for n in ["late1", "late2", "late3"] {
        put_capture(&inbox.join(n));
        fs::copy(inbox.join("cap00/exemplar.exr"), inbox.join(n).join("exemplar.exr")).unwrap();
    }
    fs::write(&config, format!("{}poll_interval_ms = 100\n[slurm]\npoll_s = 1\nbatch_ms = 200\nmax_parallel = 2\n", fs::read_to_string(&config).unwrap())).unwrap();
    std::thread::sleep(Duration::from_millis(300));
    let jobs_before = fs::read_dir(outbox.join(".slurm")).unwrap().flatten().filter(|e| e.file_name().to_string_lossy().starts_with("job-")).count();
    let o = cl.command(bin()).args(["watch", "--executor", "slurm", "--once", "--config"]).arg(&config).output().unwrap();
    assert!(o.status.success(), "watch --executor slurm: {}", String::from_utf8_lossy(&o.stderr));
    let lines = journal_lines(&outbox);
    for n in ["late1", "late2", "late3"] {
        assert_eq!(lines.iter().filter(|e| e["capture"] == n && e["state"] == "done").count(), 1, "{n} done once");
        assert_eq!(material(&outbox.join(n))["brdf"], material(&outbox.join("cap00"))["brdf"], "{n}: the estimate of cap00, its copy");
    }
    let jobs_after = fs::read_dir(outbox.join(".slurm")).unwrap().flatten().filter(|e| e.file_name().to_string_lossy().starts_with("job-")).count();
    assert_eq!(jobs_after, jobs_before + 1, "one array job for the three late captures");
    phase("watch --executor slurm");
}

#[test]
fn submit_and_task_refuse_bad_input_with_a_message_naming_it() {
    let root = scratch("slurm_bad_input");
    let missing = root.join("no-inbox");
    let o = std::process::Command::new(bin()).args(["submit", "--inbox"]).arg(&missing).arg("--outbox").arg(root.join("out")).output().unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success() && err.contains("no-inbox") && err.contains("not a folder"), "{err}");
    assert!(!root.join("out").exists(), "nothing written for a refused submit");
    // A task outside Slurm, and a manifest that is not one: exit 2, the file named.
    let o = std::process::Command::new(bin()).args(["slurm-task", "--manifest", "x.json"]).env_remove("SLURM_ARRAY_TASK_ID").env_remove("SLURM_ARRAY_JOB_ID").env_remove("SLURM_JOB_ID").output().unwrap();
    assert_eq!(o.status.code(), Some(2), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(String::from_utf8_lossy(&o.stderr).contains("SLURM_ARRAY_TASK_ID"));
    let bad = root.join("batch-bad.json");
    fs::write(&bad, "{\"schema\": \"other/1\"}").unwrap();
    let o = std::process::Command::new(bin()).args(["slurm-task", "--manifest"]).arg(&bad).env("SLURM_ARRAY_JOB_ID", "5").env("SLURM_ARRAY_TASK_ID", "0").output().unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.code() == Some(2) && err.contains("batch-bad.json") && err.contains("not a batch manifest"), "{err}");
}
