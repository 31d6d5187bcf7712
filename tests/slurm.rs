//! `swatch submit` on a real one-node Slurm started by the test (munged, slurmctld and slurmd
//! on localhost, `swatch::slurm::cluster`): 30 captures and a bad one through array jobs, one
//! running task cancelled, another requeued, the node drained and resumed; every capture ends
//! with exactly one package equal to `swatch process`'s, one journal line per version, the
//! inbox untouched and nothing left in staging. Then, each on a cluster of its own, the faults
//! Slurm itself deals out to a task held mid-job (`SWATCH_FAULT_HOLD`): its time limit
//! (`TIMEOUT`: resubmitted; a capture that always exceeds it given up after
//! `--max-submissions`), preemption by a higher-tier partition (`PREEMPTED`, requeued) and its
//! node lost to a power cut (`NODE_FAIL`, requeued once slurmd is back). Skips with a message
//! where Slurm, munge or root are missing. Every daemon and job started is stopped by the
//! cluster's Drop, also on failure.

use std::collections::{BTreeMap, BTreeSet};
use std::fs;
use std::path::{Path, PathBuf};
use std::process::Output;
use std::time::{Duration, Instant};

use serde_json::Value;
use swatch::slurm::cluster::{self, LocalCluster, Settings};
use swatch::watch::child::FAULT_HOLD_ENV;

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

fn wait_for(what: &str, cl: &LocalCluster, timeout: Duration, cond: impl FnMut() -> bool) {
    wait_every(what, cl, timeout, Duration::from_millis(50), cond);
}

/// Polls `cond` every `every` until it holds; fails with the daemons' logs after `timeout`.
fn wait_every(what: &str, cl: &LocalCluster, timeout: Duration, every: Duration, mut cond: impl FnMut() -> bool) {
    let t = Instant::now();
    while !cond() {
        assert!(t.elapsed() < timeout, "timed out after {} s waiting for {what}\n{}", timeout.as_secs(), cl.log_tail());
        std::thread::sleep(every);
    }
}

/// A requeued task waits out a begin time (`cred_expire` + 1 s, about two minutes); an
/// administrator would bring it forward like this, once it is pending again. Not to
/// `StartTime=now`: a launch within the second of the requeue meets the revoked credential of
/// the run before (slurmd compares whole seconds), and Slurm kills the task as non-startable
/// ("Job credential revoked", FAILED, not requeued); two seconds on, it cannot.
fn release_begin_time(cl: &LocalCluster, task: &str) {
    let reason = |cl: &LocalCluster| cl.client("squeue", &["-h", "-j", task, "-o", "%T|%r"]).unwrap_or_default();
    wait_every("the requeued task to wait for its begin time", cl, Duration::from_secs(120), Duration::from_millis(500), || reason(cl).contains("BeginTime"));
    wait_every("the begin time to be brought forward", cl, Duration::from_secs(60), Duration::from_millis(500), || {
        cl.client("scontrol", &["update", &format!("JobId={task}"), "StartTime=now+2"]).is_ok()
    });
    wait_every("the requeued task to be released", cl, Duration::from_secs(60), Duration::from_millis(500), || !reason(cl).contains("BeginTime"));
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
    release_begin_time(&cl, &requeued);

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

/// Captures (copies of the sample) in an inbox, a station.toml, and a folder of hold files
/// ([`FAULT_HOLD_ENV`]) for the fault tests.
struct FaultStation {
    inbox: PathBuf,
    outbox: PathBuf,
    config: PathBuf,
    holds: PathBuf,
}

impl FaultStation {
    fn new(root: &Path, names: &[&str]) -> Self {
        let st = Self { inbox: root.join("inbox"), outbox: root.join("outbox"), config: root.join("station.toml"), holds: root.join("holds") };
        for n in names {
            put_capture(&st.inbox.join(n));
        }
        fs::create_dir_all(&st.holds).unwrap();
        fs::write(&st.config, format!("inbox = {:?}\noutbox = {:?}\nsettle_ms = 200\nspeed = \"fast\"\n", st.inbox.display().to_string(), st.outbox.display().to_string())).unwrap();
        std::thread::sleep(Duration::from_millis(300));
        st
    }

    /// The job of `name` waits (its staging folder in place) until [`Self::release`].
    fn hold(&self, name: &str) {
        fs::write(self.holds.join(name), "").unwrap();
    }

    fn release(&self, name: &str) {
        fs::remove_file(self.holds.join(name)).unwrap();
    }

    /// `swatch submit` with the hold folder in its (and so the tasks') environment.
    fn submit(&self, cl: &LocalCluster, args: &[&str]) -> (String, String) {
        let o = cl.command(bin()).args(["submit", "--config"]).arg(&self.config).args(args).env(FAULT_HOLD_ENV, &self.holds).output().unwrap();
        let stderr = String::from_utf8_lossy(&o.stderr).into_owned();
        assert!(o.status.success(), "swatch submit: {stderr}");
        (String::from_utf8_lossy(&o.stdout).trim().to_string(), stderr)
    }

    /// Staging folders of `name` in the outbox.
    fn staging(&self, name: &str) -> Vec<String> {
        let prefix = format!(".{name}.staging-");
        fs::read_dir(&self.outbox).map(|d| d.flatten().map(|e| e.file_name().to_string_lossy().into_owned()).filter(|n| n.starts_with(&prefix)).collect()).unwrap_or_default()
    }

    /// Journal lines of `name` in `state`.
    fn lines(&self, name: &str, state: &str) -> Vec<Value> {
        journal_lines(&self.outbox).into_iter().filter(|e| e["capture"] == name && e["state"] == state).collect()
    }

    /// The claim files left in the outbox.
    fn claims(&self) -> Vec<String> {
        fs::read_dir(self.outbox.join(".claims")).map(|d| d.flatten().map(|e| e.file_name().to_string_lossy().into_owned()).collect()).unwrap_or_default()
    }

    /// The log of array task `task` (`JOB_TASK`).
    fn log(&self, task: &str) -> String {
        fs::read_to_string(self.outbox.join(format!(".slurm/logs/{task}.out"))).unwrap_or_default()
    }

    /// The array task (`JOB_TASK`) of `job` that runs capture `name`, from its manifest.
    fn task_of(&self, job: &str, name: &str) -> String {
        let records = swatch::slurm::manifest::jobs(&self.outbox).unwrap();
        let (_, m) = records.iter().find(|(r, _)| r.job.to_string() == job).unwrap_or_else(|| panic!("no record of job {job}"));
        let i = m.captures.iter().position(|c| c.name == name).unwrap_or_else(|| panic!("{name} is not in job {job}"));
        format!("{job}_{i}")
    }

    /// Every capture in `names` one package and one done line, no staging or set-aside folder
    /// of any capture left, the inbox as it was.
    fn assert_each_done_once(&self, names: &[&str], inbox_before: &BTreeMap<String, (u64, u128, u64)>) {
        for n in names {
            assert_eq!(self.lines(n, "done").len(), 1, "{n}: one done line: {:?}", journal_lines(&self.outbox));
            assert!(self.outbox.join(n).join("material.json").is_file() && !self.outbox.join(n).join("error.json").exists(), "{n}: one package");
        }
        for e in fs::read_dir(&self.outbox).unwrap().flatten() {
            let n = e.file_name().to_string_lossy().into_owned();
            assert!(!n.contains(".staging-") && !n.contains(".old-"), "left in the outbox: {n}");
        }
        assert_eq!(&tree(&self.inbox), inbox_before, "the inbox is untouched");
    }
}

/// A cluster folder of this test process's own (a short path: munge's socket is in it).
fn cluster_dir(what: &str) -> PathBuf {
    std::env::temp_dir().join(format!("swatch-slurm-{}-{what}", std::process::id()))
}

/// Whether `task` has left the node (neither running nor completing).
fn off_the_node(cl: &LocalCluster, task: &str) -> bool {
    !cl.client("squeue", &["-h", "-j", task, "-o", "%T"]).unwrap_or_default().lines().any(|s| s == "RUNNING" || s == "COMPLETING")
}

#[test]
fn a_task_killed_at_its_time_limit_is_redone_once_and_one_always_over_it_is_given_up() {
    if let Some(why) = cluster::unavailable() {
        eprintln!("skipped: {why}");
        return;
    }
    let t0 = Instant::now();
    let root = scratch("slurm_timeout");
    let cl = LocalCluster::start(&cluster_dir("timeout"), 2).expect("local Slurm");
    // `slow` exceeds its limit once (held on its first submission only), `stuck` every time.
    let st = FaultStation::new(&root, &["slow", "stuck"]);
    let before = tree(&st.inbox);
    st.hold("slow");
    st.hold("stuck");
    // One minute, Slurm's smallest time limit (`--time` counts in minutes).
    let args = ["--max-submissions", "2", "--", "--time=1"];
    let (job1, _) = st.submit(&cl, &args);
    let (slow1, stuck1) = (st.task_of(&job1, "slow"), st.task_of(&job1, "stuck"));
    wait_every("both tasks to hold with their staging folders", &cl, Duration::from_secs(120), Duration::from_millis(100), || {
        st.staging("slow").len() == 1 && st.staging("stuck").len() == 1
    });
    let held = Instant::now();
    // slurmctld tests time limits every 30 s (PERIODIC_TIMEOUT), so 60-90 s after the start.
    wait_every("the time limit", &cl, Duration::from_secs(240), Duration::from_millis(500), || {
        cl.ended_states(&slow1) == ["TIMEOUT"] && cl.ended_states(&stuck1) == ["TIMEOUT"]
    });
    eprintln!("slurm timeout test: TIMEOUT {:.1} s after the tasks were seen holding (--time=1)", held.elapsed().as_secs_f64());
    wait_every("the timed-out tasks to leave the node", &cl, Duration::from_secs(60), Duration::from_secs(1), || off_the_node(&cl, &slow1) && off_the_node(&cl, &stuck1));
    // Slurm's SIGTERM reached the task, which removed its staging folder; no package, the
    // capture journalled claimed only, its claim left to be taken over.
    for (n, task) in [("slow", &slow1), ("stuck", &stuck1)] {
        assert!(st.log(task).contains("stopped by a signal"), "{n}: the task saw SIGTERM:\n{}", st.log(task));
        assert!(st.staging(n).is_empty() && !st.outbox.join(n).exists(), "{n}: no staging, no package");
        assert!(st.lines(n, "claimed").len() == 1 && st.lines(n, "done").is_empty(), "{n}: claimed only");
    }
    assert_eq!(st.claims().len(), 2, "the dead tasks' claims: {:?}", st.claims());

    // The next submit sends both again; slow, no longer held, is done by its new task, which
    // takes the dead task's claim over.
    st.release("slow");
    let (job2, stderr) = st.submit(&cl, &args);
    assert!(stderr.contains("submitted 2 capture versions"), "{stderr}");
    let stuck2 = st.task_of(&job2, "stuck");
    wait_every("slow to be done", &cl, Duration::from_secs(180), Duration::from_millis(200), || !st.lines("slow", "done").is_empty());
    assert_eq!(st.lines("slow", "done")[0]["slurm"], st.task_of(&job2, "slow").as_str(), "done by the resubmitted task");
    // stuck exceeds its limit again. Not another minute and a half of waiting: its end time is
    // brought forward to now (as an administrator shortening a running job's limit), and
    // slurmctld's periodic check ends it the same way, TIMEOUT.
    wait_every("stuck to hold again", &cl, Duration::from_secs(120), Duration::from_millis(100), || st.staging("stuck").iter().any(|s| s.contains(&format!("@slurm{stuck2}"))));
    cl.client("scontrol", &["update", &format!("JobId={stuck2}"), "EndTime=now+2"]).unwrap();
    wait_every("stuck's second time limit", &cl, Duration::from_secs(120), Duration::from_millis(500), || cl.ended_states(&stuck2) == ["TIMEOUT"]);
    wait_every("the second timed-out task to leave the node", &cl, Duration::from_secs(60), Duration::from_secs(1), || off_the_node(&cl, &stuck2));

    // Submitted twice (--max-submissions 2) without finishing: given up, with the warning.
    let (job3, stderr) = st.submit(&cl, &args);
    assert!(job3.is_empty() && stderr.contains("given up on 1 (stuck)") && stderr.contains("submitted 2 times without finishing"), "{stderr}");
    st.release("stuck");
    assert!(st.lines("stuck", "done").is_empty() && st.lines("stuck", "failed").is_empty() && !st.outbox.join("stuck").exists(), "stuck: nothing final");
    assert_eq!(st.lines("slow", "claimed").len(), 2, "slow claimed once by each job");
    assert_eq!(st.claims().len(), 1, "only stuck's last (dead) claim is left: {:?}", st.claims());
    st.assert_each_done_once(&["slow"], &before);
    eprintln!("slurm timeout test: {:.1} s", t0.elapsed().as_secs_f64());
}

#[test]
fn preempted_tasks_are_requeued_or_resubmitted_and_redone_once() {
    if let Some(why) = cluster::unavailable() {
        eprintln!("skipped: {why}");
        return;
    }
    let t0 = Instant::now();
    let root = scratch("slurm_preempt");
    // Two CPUs, one swatch task on each; the urgent job needs both.
    let cl = LocalCluster::start(&cluster_dir("preempt"), 2).expect("local Slurm");
    // `victim` runs in the requeueing partition, `scavenged` (dropped after the first submit)
    // in the one whose preempted jobs are cancelled.
    let st = FaultStation::new(&root, &["victim"]);
    st.hold("victim");
    st.hold("scavenged");
    let (job, _) = st.submit(&cl, &["--", "--time=00:10:00"]);
    let task = st.task_of(&job, "victim");
    put_capture(&st.inbox.join("scavenged"));
    std::thread::sleep(Duration::from_millis(300));
    let before = tree(&st.inbox);
    let (job_s, stderr) = st.submit(&cl, &["--partition", &cl.scavenger, "--", "--time=00:10:00"]);
    assert!(stderr.contains("submitted 1 capture versions"), "only the new capture: {stderr}");
    let scavenged = st.task_of(&job_s, "scavenged");
    wait_every("both tasks to hold with their staging folders", &cl, Duration::from_secs(120), Duration::from_millis(100), || {
        st.staging("victim").len() == 1 && st.staging("scavenged").len() == 1
    });
    // A job of the higher-tier partition, running until the test lets it end.
    let gate = root.join("urgent-runs");
    fs::write(&gate, "").unwrap();
    let wrap = format!("while [ -e '{}' ]; do sleep 0.2; done", gate.display());
    let urgent = cl
        .client("sbatch", &["--parsable", &format!("--partition={}", cl.urgent), "--cpus-per-task=2", "--output=/dev/null", "--wrap", &wrap])
        .unwrap()
        .trim()
        .split(';')
        .next()
        .unwrap()
        .to_string();
    wait_every("the swatch tasks to be preempted", &cl, Duration::from_secs(120), Duration::from_millis(200), || {
        cl.ended_states(&task) == ["PREEMPTED"] && cl.ended_states(&scavenged) == ["PREEMPTED"]
    });
    wait_every("the urgent job to run", &cl, Duration::from_secs(120), Duration::from_secs(1), || cl.client("squeue", &["-h", "-j", &urgent, "-o", "%T"]).is_ok_and(|s| s.trim() == "RUNNING"));
    eprintln!("slurm preemption test: preempted and the urgent job running at {:.1} s", t0.elapsed().as_secs_f64());
    // The urgent job has both CPUs: the preempted runs have ended, their staging gone.
    for (n, t) in [("victim", &task), ("scavenged", &scavenged)] {
        assert!(st.log(t).contains("stopped by a signal"), "{n}: the task saw SIGTERM:\n{}", st.log(t));
        assert!(st.staging(n).is_empty() && !st.outbox.join(n).exists(), "{n}: no staging, no package after preemption");
    }
    let state = cl.client("squeue", &["-h", "-j", &task, "-o", "%T"]).unwrap();
    assert_eq!(state.trim(), "PENDING", "victim requeued, not ended");
    // A submit now sends the cancelled capture again, not the requeued one (queued).
    st.release("victim");
    st.release("scavenged");
    let (job_r, stderr) = st.submit(&cl, &["--", "--time=00:10:00"]);
    assert!(stderr.contains("submitted 1 capture versions") && stderr.contains("1 queued or running"), "{stderr}");
    let resubmitted = st.task_of(&job_r, "scavenged");
    // Both run once the urgent job ends, and this time are not held.
    release_begin_time(&cl, &task);
    fs::remove_file(&gate).unwrap();
    wait_every("both to be done", &cl, Duration::from_secs(180), Duration::from_millis(200), || {
        !st.lines("victim", "done").is_empty() && !st.lines("scavenged", "done").is_empty()
    });
    let log = st.log(&task);
    assert!(log.contains("restarts=0") && log.contains("restarts=1"), "one log, both runs (SLURM_RESTART_COUNT):\n{log}");
    let claimed = st.lines("victim", "claimed");
    assert!(claimed.len() == 2 && claimed.iter().all(|e| e["slurm"] == task.as_str()), "victim claimed by the task's two runs: {claimed:?}");
    let claimed: Vec<String> = st.lines("scavenged", "claimed").iter().map(|e| e["slurm"].as_str().unwrap_or("").to_string()).collect();
    assert_eq!(claimed, [scavenged.clone(), resubmitted.clone()], "scavenged claimed by the cancelled task, then taken over by the new one");
    wait_every("the tasks to end", &cl, Duration::from_secs(60), Duration::from_secs(1), || off_the_node(&cl, &task) && off_the_node(&cl, &resubmitted));
    assert_eq!(cl.ended_states(&task), ["PREEMPTED", "COMPLETED"]);
    assert_eq!((cl.ended_states(&scavenged), cl.ended_states(&resubmitted)), (vec!["PREEMPTED".to_string()], vec!["COMPLETED".to_string()]));
    assert!(st.claims().is_empty(), "no claim left: {:?}", st.claims());
    st.assert_each_done_once(&["victim", "scavenged"], &before);
    eprintln!("slurm preemption test: {:.1} s", t0.elapsed().as_secs_f64());
}

#[test]
fn a_task_on_a_lost_node_is_requeued_and_redone_once_when_the_node_is_back() {
    if let Some(why) = cluster::unavailable() {
        eprintln!("skipped: {why}");
        return;
    }
    let t0 = Instant::now();
    let root = scratch("slurm_lost_node");
    // The node is set DOWN after 10 s without an answer to slurmctld's pings (every 3 s).
    let cl = LocalCluster::start_with(&cluster_dir("lost"), Settings { cpus: 1, slurmd_timeout_s: 10 }).expect("local Slurm");
    let st = FaultStation::new(&root, &["orphan"]);
    let before = tree(&st.inbox);
    st.hold("orphan");
    let (job, _) = st.submit(&cl, &["--", "--time=00:10:00"]);
    let task = st.task_of(&job, "orphan");
    wait_every("the task to hold with its staging folder", &cl, Duration::from_secs(120), Duration::from_millis(100), || st.staging("orphan").len() == 1);
    let staged = st.staging("orphan").remove(0);
    // The power cut: slurmd, the task's slurmstepd and the task, SIGKILL; nothing is told.
    let killed = cl.kill_node().expect("killing the node");
    assert!(killed.len() >= 2, "the task's slurmstepd and its process: {killed:?}");
    wait_every("the killed processes to be gone", &cl, Duration::from_secs(30), Duration::from_millis(100), || {
        killed.iter().all(|p| fs::read_to_string(format!("/proc/{p}/stat")).map_or(true, |s| s.rsplit_once(')').is_some_and(|(_, r)| r.trim_start().starts_with('Z'))))
    });
    st.release("orphan"); // the rerun is not held
    let cut = Instant::now();
    let down = cl.wait_for_node(&["down*", "down"], Duration::from_secs(120)).expect("the node set DOWN");
    wait_every("NODE_FAIL", &cl, Duration::from_secs(60), Duration::from_millis(500), || cl.ended_states(&task) == ["NODE_FAIL"]);
    eprintln!("slurm lost-node test: node {down}, task NODE_FAIL {:.1} s after the cut", cut.elapsed().as_secs_f64());
    // What the dead writer left: its claim and its staging folder, untouched by anyone.
    assert_eq!(st.staging("orphan"), [staged.as_str()], "the dead writer's staging folder is still there");
    assert_eq!(st.claims().len(), 1, "its claim too: {:?}", st.claims());
    // The node comes back (ReturnToService=2), the requeued task runs again.
    cl.start_slurmd().expect("restarting slurmd");
    cl.wait_for_node(&["idle", "mixed", "allocated"], Duration::from_secs(120)).expect("the node back");
    release_begin_time(&cl, &task);
    wait_every("the requeued task to be done", &cl, Duration::from_secs(180), Duration::from_millis(200), || !st.lines("orphan", "done").is_empty());
    let log = st.log(&task);
    assert!(log.contains("restarts=0") && log.contains("restarts=1"), "one log, both runs:\n{log}");
    assert!(log.lines().any(|l| l.contains("removed a staging folder of a writer no longer running") && l.contains(&staged)), "the rerun removed the dead run's staging:\n{log}");
    let claimed = st.lines("orphan", "claimed");
    assert!(claimed.len() == 2 && claimed.iter().all(|e| e["slurm"] == task.as_str()), "claimed by the task's two runs: {claimed:?}");
    wait_every("the task to end", &cl, Duration::from_secs(60), Duration::from_secs(1), || off_the_node(&cl, &task));
    assert_eq!(cl.ended_states(&task), ["NODE_FAIL", "COMPLETED"]);
    assert!(st.claims().is_empty(), "no claim left: {:?}", st.claims());
    st.assert_each_done_once(&["orphan"], &before);
    eprintln!("slurm lost-node test: {:.1} s", t0.elapsed().as_secs_f64());
}
