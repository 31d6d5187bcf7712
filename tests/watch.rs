//! `swatch watch` as a real process on real folders: captures arriving in every way a
//! tethering export or an operator delivers them, kill -9 and restart, two daemons on one
//! inbox, `--once`, `swatch status`, a strict configuration.

use crate::util::{scratch, tree_hash};
use serde_json::Value;
use std::fs;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::time::{Duration, Instant};

fn bin() -> &'static str {
    env!("CARGO_BIN_EXE_swatch")
}

fn sample() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/sample_capture")
}

const INPUTS: [&str; 4] = ["exemplar.exr", "probe.exr", "mask.png", "capture.toml"];

/// A merged-HDR capture (the bundled sample) at `dst`.
fn put_capture(dst: &Path) {
    fs::create_dir_all(dst).unwrap();
    for f in INPUTS {
        fs::copy(sample().join(f), dst.join(f)).unwrap();
    }
}

/// A station folder with inbox/, outbox/ and a fast station.toml.
struct Station {
    root: PathBuf,
    inbox: PathBuf,
    outbox: PathBuf,
    config: PathBuf,
}

fn station(name: &str, workers: usize) -> Station {
    station_with(name, workers, "")
}

/// [`station`] with further station.toml lines.
fn station_with(name: &str, workers: usize, extra: &str) -> Station {
    let root = scratch(&format!("watch_{name}"));
    let (inbox, outbox) = (root.join("inbox"), root.join("outbox"));
    fs::create_dir_all(&inbox).unwrap();
    let config = root.join("station.toml");
    fs::write(
        &config,
        format!(
            "inbox = {:?}\noutbox = {:?}\nworkers = {workers}\nsettle_ms = 300\npoll_interval_ms = 200\ngrace_s = 30\non_finished = \"keep\"\nspeed = \"fast\"\n{extra}",
            inbox.display().to_string(),
            outbox.display().to_string()
        ),
    )
    .unwrap();
    Station { root, inbox, outbox, config }
}

impl Station {
    fn spawn(&self, extra: &[&str], log: &str) -> Child {
        let log = fs::File::create(self.root.join(log)).unwrap();
        Command::new(bin())
            .arg("watch")
            .arg("--config")
            .arg(&self.config)
            .args(extra)
            .stdout(Stdio::null())
            .stderr(Stdio::from(log))
            .spawn()
            .expect("start swatch watch")
    }

    fn once(&self) -> Output {
        Command::new(bin()).arg("watch").arg("--config").arg(&self.config).arg("--once").output().expect("run swatch watch --once")
    }

    fn journal(&self) -> Vec<Value> {
        fs::read_to_string(self.outbox.join("journal.jsonl"))
            .unwrap_or_default()
            .lines()
            .map(|l| serde_json::from_str(l).expect("journal line is JSON"))
            .collect()
    }

    /// Journal lines for `capture` in `state`.
    fn count(&self, capture: &str, state: &str) -> usize {
        self.journal().iter().filter(|e| e["capture"] == capture && e["state"] == state).count()
    }
}

fn wait_for(what: &str, timeout: Duration, mut cond: impl FnMut() -> bool) {
    let t = Instant::now();
    while !cond() {
        assert!(t.elapsed() < timeout, "timed out waiting for {what}");
        std::thread::sleep(Duration::from_millis(25));
    }
}

fn sigterm(child: &Child) {
    let ok = Command::new("kill").arg("-TERM").arg(child.id().to_string()).status().unwrap().success();
    assert!(ok, "kill -TERM failed");
}

fn wait_exit(child: &mut Child, timeout: Duration) -> std::process::ExitStatus {
    let t = Instant::now();
    loop {
        if let Some(s) = child.try_wait().unwrap() {
            return s;
        }
        if t.elapsed() > timeout {
            let _ = child.kill();
            panic!("the daemon did not exit within {timeout:?}");
        }
        std::thread::sleep(Duration::from_millis(25));
    }
}

/// Every file under `dir` with its size, mtime and a content hash.
/// No staging or set-aside folder in the outbox, no claim left.
fn outbox_clean(outbox: &Path) {
    for e in fs::read_dir(outbox).unwrap().flatten() {
        let n = e.file_name().to_string_lossy().into_owned();
        assert!(!n.contains(".staging-") && !n.contains(".old-"), "left behind in the outbox: {n}");
    }
    let claims: Vec<_> = fs::read_dir(outbox.join(".claims")).map(|d| d.flatten().map(|e| e.file_name()).collect()).unwrap_or_default();
    assert!(claims.is_empty(), "claims left: {claims:?}");
}

fn has_package(outbox: &Path, name: &str) -> bool {
    outbox.join(name).join("material.json").is_file()
}

fn has_error(outbox: &Path, name: &str) -> bool {
    outbox.join(name).join("error.json").is_file()
}

fn typo_capture(dst: &Path) {
    put_capture(dst);
    fs::write(dst.join("capture.toml"), "[exemplar]\nroi = \"mask.png\"\n\n[probe]\nkidn = \"equirect\"\n").unwrap();
}

fn bad_bracket_capture(dst: &Path) {
    fs::create_dir_all(dst.join("exemplar")).unwrap();
    // A JPEG cut off after its first bytes, like an interrupted card copy.
    fs::write(dst.join("exemplar/IMG_0001.jpg"), [0xff, 0xd8, 0xff, 0xe0, 0x00, 0x10, b'J', b'F', b'I', b'F', 0]).unwrap();
    fs::write(dst.join("exemplar/IMG_0002.jpg"), [0xff, 0xd8, 0xff]).unwrap();
    for f in ["probe.exr", "mask.png", "capture.toml"] {
        fs::copy(sample().join(f), dst.join(f)).unwrap();
    }
}

#[test]
fn watch_turns_each_capture_dropped_while_running_into_one_package_or_error() {
    let st = station("drops", 2);
    // The flag overrides the file's 300 ms: the 100 ms gaps below stay well inside it on a
    // loaded machine.
    let mut daemon = st.spawn(&["--settle-ms", "800"], "daemon.log");
    std::thread::sleep(Duration::from_millis(300));
    let pause = || std::thread::sleep(Duration::from_millis(100));

    // capture.toml first, then the images one by one (each gap shorter than the settle time).
    let a = st.inbox.join("slow_toml_first");
    fs::create_dir_all(&a).unwrap();
    for f in ["capture.toml", "exemplar.exr", "probe.exr", "mask.png"] {
        fs::copy(sample().join(f), a.join(f)).unwrap();
        pause();
    }
    // The images first, capture.toml last.
    let b = st.inbox.join("slow_toml_last");
    fs::create_dir_all(&b).unwrap();
    for f in INPUTS {
        fs::copy(sample().join(f), b.join(f)).unwrap();
        pause();
    }
    // cp -r of a whole capture, and an mv of one prepared outside the inbox.
    assert!(Command::new("cp").arg("-r").arg(sample()).arg(st.inbox.join("copied")).status().unwrap().success());
    let outside = st.root.join("prepared");
    put_capture(&outside.join("moved"));
    bad_bracket_capture(&outside.join("bad_bracket"));
    typo_capture(&outside.join("typo"));
    for n in ["moved", "bad_bracket", "typo"] {
        assert!(Command::new("mv").arg(outside.join(n)).arg(st.inbox.join(n)).status().unwrap().success());
    }
    let before = tree_hash(&st.inbox);

    let good = ["slow_toml_first", "slow_toml_last", "copied", "moved"];
    let bad = ["bad_bracket", "typo"];
    wait_for("every package and error.json", Duration::from_secs(90), || {
        good.iter().all(|n| st.count(n, "done") == 1) && bad.iter().all(|n| st.count(n, "failed") == 1)
    });
    // Nothing is processed a second time while the daemon keeps watching.
    std::thread::sleep(Duration::from_millis(1200));
    sigterm(&daemon);
    let status = wait_exit(&mut daemon, Duration::from_secs(30));
    let log = fs::read_to_string(st.root.join("daemon.log")).unwrap();
    assert!(status.success(), "exit {status:?}\n{log}");

    for n in good {
        assert!(has_package(&st.outbox, n), "{n}: no package\n{log}");
        assert!(!has_error(&st.outbox, n), "{n}: error.json beside a package");
        assert_eq!((st.count(n, "claimed"), st.count(n, "done"), st.count(n, "failed")), (1, 1, 0), "{n}\n{log}");
    }
    for n in bad {
        assert!(has_error(&st.outbox, n) && !has_package(&st.outbox, n), "{n}\n{log}");
        assert_eq!((st.count(n, "claimed"), st.count(n, "done"), st.count(n, "failed")), (1, 0, 1), "{n}");
    }
    let typo: Value = serde_json::from_str(&fs::read_to_string(st.outbox.join("typo/error.json")).unwrap()).unwrap();
    assert!(typo["message"].as_str().unwrap().contains("kidn"), "{typo}");
    let bracket: Value = serde_json::from_str(&fs::read_to_string(st.outbox.join("bad_bracket/error.json")).unwrap()).unwrap();
    assert!(bracket["message"].as_str().unwrap().contains("IMG_000"), "{bracket}");
    assert!(log.contains("settle_ms=800"), "--settle-ms overrides the file\n{log}");
    assert!(log.contains("capture seen") && log.contains("claimed") && log.contains("done:") && log.contains("failed"), "{log}");
    outbox_clean(&st.outbox);
    assert_eq!(tree_hash(&st.inbox), before, "the inbox was modified");
}

#[test]
fn watch_killed_mid_job_redoes_it_on_restart_and_leaves_nothing_behind() {
    let st = station("kill9", 1);
    for n in ["k1", "k2", "k3"] {
        put_capture(&st.inbox.join(n));
    }
    // A staging folder of a process long gone.
    fs::create_dir_all(st.outbox.join(".ghost.staging-4000000000")).unwrap();
    let before = tree_hash(&st.inbox);
    let mut daemon = st.spawn(&[], "first.log");
    wait_for("a first claim", Duration::from_secs(30), || st.journal().iter().any(|e| e["state"] == "claimed"));
    std::thread::sleep(Duration::from_millis(150));
    daemon.kill().unwrap(); // SIGKILL
    daemon.wait().unwrap();
    let unfinished = st.journal().iter().filter(|e| e["state"] == "claimed").count() > st.journal().iter().filter(|e| e["state"] == "done").count();

    let o = st.once();
    let log = String::from_utf8_lossy(&o.stderr).into_owned();
    assert!(o.status.success(), "{log}");
    for n in ["k1", "k2", "k3"] {
        assert!(has_package(&st.outbox, n), "{n}\n{log}");
        assert_eq!(st.count(n, "done"), 1, "{n}: one done line\n{log}");
        assert!(st.count(n, "claimed") >= 1);
    }
    if unfinished {
        assert!(st.journal().iter().filter(|e| e["state"] == "claimed").count() == 4, "the killed job is claimed again: {:?}", st.journal());
    }
    assert!(!st.outbox.join(".ghost.staging-4000000000").exists(), "stale staging folder kept");
    outbox_clean(&st.outbox);
    assert_eq!(tree_hash(&st.inbox), before, "the inbox was modified");
}

#[test]
fn two_daemons_on_one_inbox_process_every_capture_once() {
    let st = station("pair", 1);
    let names: Vec<String> = (0..6).map(|i| format!("p{i}")).collect();
    for n in &names {
        put_capture(&st.inbox.join(n));
    }
    let mut a = st.spawn(&["--once"], "a.log");
    let mut b = st.spawn(&["--once"], "b.log");
    let (sa, sb) = (wait_exit(&mut a, Duration::from_secs(90)), wait_exit(&mut b, Duration::from_secs(90)));
    let logs = format!("{}\n{}", fs::read_to_string(st.root.join("a.log")).unwrap(), fs::read_to_string(st.root.join("b.log")).unwrap());
    assert!(sa.success() && sb.success(), "{logs}");
    for n in &names {
        assert!(has_package(&st.outbox, n), "{n}");
        assert_eq!((st.count(n, "claimed"), st.count(n, "done")), (1, 1), "{n}: processed once\n{logs}");
    }
    outbox_clean(&st.outbox);
}

#[test]
fn once_drains_exits_and_status_summarises_the_journal() {
    let st = station("once", 2);
    put_capture(&st.inbox.join("good1"));
    put_capture(&st.inbox.join("good2"));
    typo_capture(&st.inbox.join("typo"));
    // Not a capture yet: no capture.toml, left alone.
    fs::create_dir_all(st.inbox.join("arriving")).unwrap();
    fs::copy(sample().join("probe.exr"), st.inbox.join("arriving/probe.exr")).unwrap();

    let o = st.once();
    let log = String::from_utf8_lossy(&o.stderr).into_owned();
    assert_eq!(o.status.code(), Some(1), "a failed capture makes --once exit 1\n{log}");
    assert!(log.contains("1 of 3 captures failed"), "{log}");
    assert!(has_package(&st.outbox, "good1") && has_package(&st.outbox, "good2") && has_error(&st.outbox, "typo"));
    assert!(!st.outbox.join("arriving").exists());
    let lines = st.journal().len();
    assert_eq!(lines, 6, "{:?}", st.journal());

    let s = Command::new(bin()).arg("status").arg(&st.outbox).output().unwrap();
    let text = String::from_utf8_lossy(&s.stdout).into_owned();
    assert!(s.status.success(), "{}", String::from_utf8_lossy(&s.stderr));
    for want in ["done: 2", "failed: 1", "claimed but not finished: 0", "last 6 entries", "good1", "typo"] {
        assert!(text.contains(want), "status lacks {want:?}:\n{text}");
    }

    // Run again: everything is journalled, nothing is redone, nothing failed in this run.
    let o = st.once();
    let log = String::from_utf8_lossy(&o.stderr).into_owned();
    assert!(o.status.success(), "{log}");
    assert!(log.contains("skipped"), "{log}");
    // Nothing appended; the start compacted the journal to its 3 final lines (issue 9 point 6).
    let finals = st.journal();
    assert_eq!(finals.len(), lines / 2, "{finals:?}");
    assert!(finals.iter().all(|e| e["state"] == "done" || e["state"] == "failed"), "{finals:?}");

    // A capture changed after processing is a new version: processed again, package replaced.
    let toml = st.inbox.join("good1/capture.toml");
    let text = fs::read_to_string(&toml).unwrap();
    std::thread::sleep(Duration::from_millis(20));
    fs::write(&toml, text + "\n").unwrap();
    std::thread::sleep(Duration::from_millis(350));
    let o = st.once();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let versions: Vec<String> =
        st.journal().iter().filter(|e| e["capture"] == "good1" && e["state"] == "done").map(|e| e["version"].to_string()).collect();
    assert_eq!(versions.len(), 2, "{versions:?}");
    assert_ne!(versions[0], versions[1]);
    assert!(has_package(&st.outbox, "good1"));
    outbox_clean(&st.outbox);
}

#[test]
fn station_config_is_strict_and_names_the_key_and_line() {
    let st = station("config", 1);
    let bad = st.root.join("bad.toml");
    fs::write(&bad, "inbox = \"in\"\noutbox = \"out\"\nsetle_ms = 300\n").unwrap();
    let o = Command::new(bin()).args(["watch", "--once", "--config"]).arg(&bad).output().unwrap();
    let err = String::from_utf8_lossy(&o.stderr).into_owned();
    assert!(!o.status.success());
    assert!(err.contains("setle_ms") && err.contains("line 3") && err.contains("bad.toml"), "{err}");

    let o = Command::new(bin()).args(["watch", "--once", "--config"]).arg(st.root.join("missing.toml")).output().unwrap();
    let err = String::from_utf8_lossy(&o.stderr).into_owned();
    assert!(!o.status.success() && err.contains("missing.toml"), "{err}");

    // A wrong type names the key, not only the line.
    let typed = st.root.join("typed.toml");
    fs::write(&typed, "inbox = \"in\"\nworkers = \"two\"\n").unwrap();
    let o = Command::new(bin()).args(["watch", "--once", "--config"]).arg(&typed).output().unwrap();
    let err = String::from_utf8_lossy(&o.stderr).into_owned();
    assert!(!o.status.success());
    assert!(err.contains("typed.toml") && err.contains("line 2: workers: invalid type: string \"two\""), "{err}");

    let wrong = st.root.join("wrong.toml");
    fs::write(&wrong, "on_finished = \"delete\"\n").unwrap();
    let o = Command::new(bin()).args(["watch", "--once", "--config"]).arg(&wrong).output().unwrap();
    let err = String::from_utf8_lossy(&o.stderr).into_owned();
    assert!(!o.status.success() && err.contains("line 1") && err.contains("delete"), "{err}");

    // A configured camera response that cannot be read stops the station at start-up.
    let resp = st.root.join("resp.toml");
    fs::write(&resp, "response = \"calib/no_such_camera.json\"\n").unwrap();
    let o = Command::new(bin()).args(["watch", "--once", "--config"]).arg(&resp).current_dir(&st.root).output().unwrap();
    let err = String::from_utf8_lossy(&o.stderr).into_owned();
    assert!(!o.status.success() && err.contains("no_such_camera.json"), "{err}");

    // No config and no flags: ./inbox and ./outbox of the working directory.
    let cwd = st.root.join("plain");
    fs::create_dir_all(&cwd).unwrap();
    let o = Command::new(bin()).args(["watch", "--once"]).current_dir(&cwd).output().unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(cwd.join("inbox").is_dir() && cwd.join("outbox").is_dir());

    let o = Command::new(bin()).arg("status").arg(&st.root).output().unwrap();
    assert!(!o.status.success() && String::from_utf8_lossy(&o.stderr).contains("journal.jsonl"));
}

#[test]
fn sigterm_lets_the_running_job_finish_and_exits_zero() {
    let st = station("sigterm", 1);
    put_capture(&st.inbox.join("t1"));
    let mut daemon = st.spawn(&[], "daemon.log");
    wait_for("the claim", Duration::from_secs(30), || st.count("t1", "claimed") == 1);
    sigterm(&daemon);
    let status = wait_exit(&mut daemon, Duration::from_secs(40));
    let log = fs::read_to_string(st.root.join("daemon.log")).unwrap();
    assert!(status.success(), "{status:?}\n{log}");
    assert!(log.contains("stopping"), "{log}");
    assert_eq!(st.count("t1", "done"), 1, "{log}");
    assert!(has_package(&st.outbox, "t1"));
    outbox_clean(&st.outbox);
}

#[test]
fn a_panicking_job_gets_error_json_and_the_daemon_goes_on() {
    let st = station("panic", 1);
    put_capture(&st.inbox.join("boom"));
    put_capture(&st.inbox.join("fine"));
    let o = Command::new(bin()).arg("watch").arg("--config").arg(&st.config).arg("--once").env("SWATCH_FAULT_PANIC", "boom").output().unwrap();
    let log = String::from_utf8_lossy(&o.stderr).into_owned();
    assert_eq!(o.status.code(), Some(1), "{log}");
    let e: Value = serde_json::from_str(&fs::read_to_string(st.outbox.join("boom/error.json")).expect("error.json for the panicked job")).unwrap();
    assert_eq!(e["stage"], "internal");
    assert!(e["message"].as_str().unwrap().contains("crashed"), "{e}");
    assert!(has_package(&st.outbox, "fine"), "{log}");
    assert_eq!((st.count("boom", "failed"), st.count("fine", "done")), (1, 1));
    outbox_clean(&st.outbox);
}

#[test]
fn sigterm_past_the_grace_period_exits_zero_without_staging_and_restart_redoes_the_job() {
    let st = station("grace", 1);
    put_capture(&st.inbox.join("g1"));
    let mut daemon = st.spawn(&["--grace-s", "0"], "daemon.log");
    wait_for("the claim", Duration::from_secs(30), || st.count("g1", "claimed") == 1);
    sigterm(&daemon);
    let status = wait_exit(&mut daemon, Duration::from_secs(10));
    let log = fs::read_to_string(st.root.join("daemon.log")).unwrap();
    assert!(status.success(), "{status:?}\n{log}");
    for e in fs::read_dir(&st.outbox).unwrap().flatten() {
        assert!(!e.file_name().to_string_lossy().contains(".staging-"), "staging left: {:?}\n{log}", e.file_name());
    }
    let o = st.once();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert_eq!(st.count("g1", "done"), 1);
    assert!(has_package(&st.outbox, "g1"));
    outbox_clean(&st.outbox);
}

#[test]
fn a_poison_header_gets_error_json_and_the_capture_beside_it_is_processed() {
    let st = station("poison", 1);
    put_capture(&st.inbox.join("a_poison_exr"));
    crate::util::write_huge_exr(&st.inbox.join("a_poison_exr/exemplar.exr"), 100_000, 100_000);
    put_capture(&st.inbox.join("b_poison_png"));
    crate::util::write_huge_png(&st.inbox.join("b_poison_png/mask.png"), 100_000, 100_000);
    put_capture(&st.inbox.join("c_good"));
    let o = st.once();
    let log = String::from_utf8_lossy(&o.stderr).into_owned();
    assert_eq!(o.status.code(), Some(1), "two failed captures, no abort\n{log}");
    assert!(log.contains("2 of 3 captures failed"), "{log}");
    for (n, file) in [("a_poison_exr", "exemplar.exr"), ("b_poison_png", "mask.png")] {
        let e: Value = serde_json::from_str(&fs::read_to_string(st.outbox.join(n).join("error.json")).expect("error.json")).unwrap();
        let m = e["message"].as_str().unwrap();
        assert!(m.contains(file) && m.contains("100000 x 100000"), "{e}");
        assert_eq!(st.count(n, "failed"), 1);
    }
    assert!(has_package(&st.outbox, "c_good"), "{log}");
    assert_eq!(st.count("c_good", "done"), 1);
    // Nothing to redo: a second run finds every version journalled.
    let o = st.once();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    outbox_clean(&st.outbox);
}

fn error_json(outbox: &Path, name: &str) -> Value {
    let p = outbox.join(name).join("error.json");
    serde_json::from_str(&fs::read_to_string(&p).unwrap_or_else(|e| panic!("{}: {e}", p.display()))).unwrap()
}

#[test]
fn aborting_segfaulting_oversized_and_hanging_jobs_end_alone_with_error_json() {
    // Each job in its own process: 10 s a job at most (a good capture takes about 3 s on a
    // loaded machine), 2 GiB of address space.
    let st = station_with("isolated", 2, "job_timeout_s = 10\njob_memory_mb = 2048\n");
    for n in ["abort", "segv", "alloc", "hang", "good"] {
        put_capture(&st.inbox.join(n));
    }
    let t = Instant::now();
    let o = Command::new(bin())
        .arg("watch")
        .arg("--config")
        .arg(&st.config)
        .arg("--once")
        .env("SWATCH_FAULT_ABORT", "abort")
        .env("SWATCH_FAULT_SEGV", "segv")
        .env("SWATCH_FAULT_ALLOC", "alloc")
        .env("SWATCH_FAULT_HANG", "hang")
        .output()
        .unwrap();
    let log = String::from_utf8_lossy(&o.stderr).into_owned();
    assert_eq!(o.status.code(), Some(1), "four failed captures, the daemon itself fine\n{log}");
    assert!(log.contains("4 of 5 captures failed"), "{log}");
    assert!(has_package(&st.outbox, "good") && !has_error(&st.outbox, "good"), "{log}");
    for (n, signal) in [("abort", "SIGABRT"), ("segv", "SIGSEGV"), ("alloc", "SIGABRT")] {
        let e = error_json(&st.outbox, n);
        let m = e["message"].as_str().unwrap();
        assert_eq!(e["stage"], "crashed", "{n}: {e}");
        assert!(m.contains(signal) && m.contains("2 times"), "{n}: {e}");
        assert_eq!((st.count(n, "claimed"), st.count(n, "failed"), st.count(n, "done")), (1, 1, 0), "{n}");
    }
    // The allocation was refused by the limit (an overcommitting kernel grants 8 GiB of
    // untouched memory without one), and the child's own last words reached the log.
    let alloc = error_json(&st.outbox, "alloc");
    assert!(alloc["message"].as_str().unwrap().contains("memory allocation of 8589934592 bytes failed"), "{alloc}");
    assert!(alloc["message"].as_str().unwrap().contains("job_memory_mb = 2048"), "{alloc}");
    assert!(log.contains("fault injected by SWATCH_FAULT_ABORT") && log.contains("capture=abort"), "child lines in the log\n{log}");
    let hang = error_json(&st.outbox, "hang");
    assert_eq!(hang["stage"], "timeout", "{hang}");
    assert!(hang["message"].as_str().unwrap().contains("job_timeout_s = 10"), "{hang}");
    assert!(t.elapsed() >= Duration::from_secs(20), "the hang was given its 10 s twice");
    outbox_clean(&st.outbox);
    // Every version is final: the next run ends at once, successfully.
    let o = st.once();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
}

/// A small tmpfs mounted over a folder, unmounted when dropped (also when the test fails).
struct Tmpfs(PathBuf);

impl Tmpfs {
    fn mount(at: &Path, size: &str) -> Option<Self> {
        fs::create_dir_all(at).unwrap();
        let ok = Command::new("mount").args(["-t", "tmpfs", "-o", &format!("size={size}"), "tmpfs"]).arg(at).status().is_ok_and(|s| s.success());
        ok.then(|| Self(at.to_path_buf()))
    }

    fn remount(&self, opts: &str) {
        assert!(Command::new("mount").args(["-o", &format!("remount,{opts}")]).arg(&self.0).status().unwrap().success(), "remount {opts}");
    }
}

impl Drop for Tmpfs {
    fn drop(&mut self) {
        let _ = Command::new("umount").arg("-l").arg(&self.0).status();
    }
}

#[test]
fn a_full_or_read_only_outbox_is_retried_never_turned_into_error_json_and_once_ends() {
    let st = station("fulldisk", 1);
    let Some(disk) = Tmpfs::mount(&st.outbox, "4m") else {
        eprintln!("skipping: cannot mount a tmpfs here (needs root and mount permission)");
        return;
    };
    put_capture(&st.inbox.join("disk"));
    let o = st.once();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(has_package(&st.outbox, "disk"));
    let before = tree_hash(&st.outbox.join("disk"));

    // A new version of the capture, and a disk with room for the claim and the journal but
    // not for the package (1.5 MB); then a disk without room for anything.
    let toml = st.inbox.join("disk/capture.toml");
    fs::write(&toml, fs::read_to_string(&toml).unwrap() + "\n").unwrap();
    let filler = st.outbox.join("filler");
    let stat = Command::new("stat").args(["-f", "-c", "%a %S"]).arg(&st.outbox).output().unwrap();
    let free: Vec<u64> = String::from_utf8_lossy(&stat.stdout).split_whitespace().map(|v| v.parse().unwrap()).collect();
    let keep = 256 << 10;
    fs::write(&filler, vec![0u8; (free[0] * free[1]).saturating_sub(keep) as usize]).unwrap();
    std::thread::sleep(Duration::from_millis(350));
    for (what, journalled) in [("no room for the package", true), ("no room at all", false)] {
        let t = Instant::now();
        let o = st.once();
        let log = String::from_utf8_lossy(&o.stderr).into_owned();
        assert!(!o.status.success(), "{what}: a capture that could not be written fails the run\n{log}");
        assert!(t.elapsed() < Duration::from_secs(120), "{what}: --once does not loop");
        assert!(log.contains("the outbox could not be written for 1: disk:") && log.contains("No space left on device"), "{what}\n{log}");
        assert!(log.contains("trying again"), "{what}: the retries are logged\n{log}");
        assert!(!has_error(&st.outbox, "disk"), "{what}: no error.json over the good package\n{log}");
        assert_eq!(tree_hash(&st.outbox.join("disk")), before, "{what}: the previous package is untouched");
        assert_eq!(st.count("disk", "failed"), 0, "{what}: nothing journalled final\n{log}");
        assert_eq!(st.count("disk", "done"), 1);
        if journalled {
            // The start compacted the first version's claimed + done to its done line.
            assert_eq!(st.count("disk", "claimed"), 3, "{what}: three tries\n{log}");
        }
        outbox_clean(&st.outbox);
        let mut f = fs::OpenOptions::new().append(true).open(&filler).unwrap();
        let _ = std::io::Write::write_all(&mut f, &vec![0u8; keep as usize]);
    }

    // Read-only: the claim cannot be created; the same, quickly.
    fs::remove_file(&filler).unwrap();
    disk.remount("ro");
    let o = st.once();
    let log = String::from_utf8_lossy(&o.stderr).into_owned();
    assert!(!o.status.success(), "{log}");
    assert!(log.contains("could not be written") && log.contains("Read-only file system") && log.contains(".claims"), "{log}");
    assert_eq!(tree_hash(&st.outbox.join("disk")), before);

    // Space again: the new version gets its package.
    disk.remount("rw");
    let o = st.once();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert_eq!(st.count("disk", "done"), 2);
    assert!(has_package(&st.outbox, "disk") && !has_error(&st.outbox, "disk"));
    outbox_clean(&st.outbox);
}

#[test]
fn odd_capture_names_are_handled_and_logged_and_station_files_keep_their_place() {
    use std::os::unix::ffi::OsStrExt;
    let st = station("names", 2);
    let long = format!("long_{}", "n".repeat(245)); // 250 bytes: the claim name used to pass NAME_MAX
    for n in ["journal.jsonl", "index.html", "plain", long.as_str(), ".hidden", "dir_loop", "file_loop"] {
        put_capture(&st.inbox.join(n));
    }
    put_capture(&st.inbox.join(std::ffi::OsStr::from_bytes(b"caf\xe9")));
    std::os::unix::fs::symlink(".", st.inbox.join("dir_loop/loop")).unwrap();
    fs::remove_file(st.inbox.join("file_loop/exemplar.exr")).unwrap();
    std::os::unix::fs::symlink("exemplar.exr", st.inbox.join("file_loop/exemplar.exr")).unwrap();

    let o = st.once();
    let log = String::from_utf8_lossy(&o.stderr).into_owned();
    assert_eq!(o.status.code(), Some(1), "{log}");
    for n in ["plain", long.as_str(), "dir_loop"] {
        assert!(has_package(&st.outbox, n), "{n}\n{log}");
        assert_eq!(st.count(n, "done"), 1, "{n}");
    }
    assert!(has_error(&st.outbox, "file_loop"), "{log}");
    assert!(log.contains("symbolic link loop inside the capture") && log.contains("link=loop") && log.contains("link=exemplar.exr"), "{log}");
    // The station's own files stayed what they are; the captures named like them were refused.
    assert!(st.outbox.join("journal.jsonl").is_file() && st.outbox.join("index.html").is_file(), "{log}");
    assert!(!st.journal().is_empty());
    for n in ["journal.jsonl", "index.html"] {
        assert!(log.contains(&format!("not processed: the outbox keeps the station's own {n}")), "{n}\n{log}");
        assert_eq!(st.count(n, "claimed"), 0);
    }
    assert!(log.contains("not valid UTF-8") && log.contains("caf\u{fffd}"), "{log}");
    assert!(log.contains(".hidden") && log.contains("begins with a dot"), "{log}");
    assert!(log.contains("not processed for their names"), "--once says so at the end\n{log}");
    outbox_clean(&st.outbox);

    // The next start is fine: nothing redone (it may compact the claimed lines away, so the
    // finished lines are compared), the same refusals.
    let finished = |st: &Station| st.journal().into_iter().filter(|e| e["state"] != "claimed").collect::<Vec<_>>();
    let before = finished(&st);
    let o = st.once();
    let log = String::from_utf8_lossy(&o.stderr).into_owned();
    assert_eq!(o.status.code(), Some(1), "{log}");
    assert!(log.contains("skipped") && log.contains("not processed for their names") && !log.contains("failed at"), "{log}");
    assert_eq!(finished(&st), before);
    assert!(st.journal().iter().all(|e| e["state"] != "claimed"), "no version claimed again");
}

#[test]
fn two_versions_of_one_capture_on_two_daemons_take_turns() {
    // Two inboxes, one outbox: daemon A sees version 1 of `shared`, daemon B version 2.
    let st = station("versions", 1);
    let other_inbox = st.root.join("inbox_b");
    let config_b = st.root.join("station_b.toml");
    fs::write(&config_b, fs::read_to_string(&st.config).unwrap().replace(&format!("{:?}", st.inbox.display().to_string()), &format!("{:?}", other_inbox.display().to_string()))).unwrap();
    put_capture(&st.inbox.join("shared"));
    put_capture(&other_inbox.join("shared"));
    let toml = other_inbox.join("shared/capture.toml");
    fs::write(&toml, fs::read_to_string(&toml).unwrap() + "\n").unwrap();
    std::thread::sleep(Duration::from_millis(350));
    let mut a = st.spawn(&["--once"], "a.log");
    let mut b = Command::new(bin())
        .args(["watch", "--once", "--config"])
        .arg(&config_b)
        .stderr(Stdio::from(fs::File::create(st.root.join("b.log")).unwrap()))
        .spawn()
        .unwrap();
    let (sa, sb) = (wait_exit(&mut a, Duration::from_secs(90)), wait_exit(&mut b, Duration::from_secs(90)));
    let logs = format!("{}\n{}", fs::read_to_string(st.root.join("a.log")).unwrap(), fs::read_to_string(st.root.join("b.log")).unwrap());
    assert!(sa.success() && sb.success(), "{logs}");
    // Both versions done, one after the other: no claimed line of one between the other's
    // claimed and done.
    let j: Vec<Value> = st.journal().into_iter().filter(|e| e["capture"] == "shared").collect();
    let states: Vec<&str> = j.iter().map(|e| e["state"].as_str().unwrap()).collect();
    assert_eq!(states, ["claimed", "done", "claimed", "done"], "{j:?}\n{logs}");
    assert_eq!(j[0]["version"], j[1]["version"]);
    assert_eq!(j[2]["version"], j[3]["version"]);
    assert_ne!(j[0]["version"], j[2]["version"]);
    assert!(has_package(&st.outbox, "shared"));
    outbox_clean(&st.outbox);
}

// ---- Issue 9 points 6 and 7: journal growth, multi-host staging ----

/// Modification times of every file of a package, to tell a redone package from a kept one.
fn package_mtimes(dir: &Path) -> Vec<(String, std::time::SystemTime)> {
    let mut out: Vec<_> = fs::read_dir(dir)
        .unwrap()
        .flatten()
        .map(|e| (e.file_name().to_string_lossy().into_owned(), e.metadata().unwrap().modified().unwrap()))
        .collect();
    out.sort();
    out
}

#[test]
fn a_restart_after_the_journal_is_compacted_redoes_nothing() {
    let s = station("compact_restart", 2);
    for name in ["one", "two"] {
        put_capture(&s.inbox.join(name));
    }
    std::thread::sleep(Duration::from_millis(400));
    assert!(s.once().status.success());
    assert_eq!((s.count("one", "done"), s.count("two", "done"), s.journal().len()), (1, 1, 4), "claimed + done each");
    let before: Vec<_> = ["one", "two"].iter().map(|n| package_mtimes(&s.outbox.join(n))).collect();
    // The next start compacts (2 claimed lines of 4 can go) and skips both versions.
    let o = s.once();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(stderr.contains("journal compacted"), "{stderr}");
    let lines = s.journal();
    assert_eq!(lines.len(), 2, "one done line per version: {lines:?}");
    assert!(lines.iter().all(|e| e["state"] == "done"));
    // And again, on the compacted journal: nothing redone, nothing compacted.
    let o = s.once();
    assert!(o.status.success());
    assert!(!String::from_utf8_lossy(&o.stderr).contains("journal compacted"));
    assert_eq!(s.journal().len(), 2);
    let after: Vec<_> = ["one", "two"].iter().map(|n| package_mtimes(&s.outbox.join(n))).collect();
    assert_eq!(before, after, "no package rewritten");
    outbox_clean(&s.outbox);
}

#[test]
fn staging_of_another_host_is_left_alone_and_that_of_a_dead_local_process_is_removed() {
    let s = station("staging_hosts", 1);
    fs::create_dir_all(&s.outbox).unwrap();
    let host = swatch::owner::hostname();
    // A process of this host that has exited: its pid is free (a reused pid would only keep
    // the folder, never remove a live one).
    let mut dead = Command::new("true").spawn().unwrap();
    dead.wait().unwrap();
    let live = Command::new("sleep").arg("30").spawn().unwrap();
    struct Kill(Child);
    impl Drop for Kill {
        fn drop(&mut self) {
            let _ = self.0.kill();
            let _ = self.0.wait();
        }
    }
    let live = Kill(live);
    let folders = [
        (format!(".cap.staging-{}@{host}", dead.id()), false),
        (format!(".cap.old-{}@{host}", dead.id()), false),
        (format!(".cap.staging-{}@{host}", live.0.id()), true),
        (format!(".cap.staging-{}@another-host.example", dead.id()), true),
        (format!(".cap.old-{}@another-host.example", dead.id()), true),
    ];
    for (f, _) in &folders {
        fs::create_dir_all(s.outbox.join(f)).unwrap();
        fs::write(s.outbox.join(f).join("material.json"), "{}").unwrap();
    }
    let o = s.once();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    for (f, kept) in &folders {
        assert_eq!(s.outbox.join(f).join("material.json").is_file(), *kept, "{f}: kept should be {kept}");
    }
}
