//! The systemd deployment in `deploy/`: the units verify, they are what the
//! configuration schema generates, they carry the real-time contract, the
//! host configurations check, and `install.sh` installs them.
//!
//! `systemd-analyze` comes with Debian's `systemd` package.

use haptop_e2e::{bin_dir, haptop};
use std::path::{Path, PathBuf};
use std::process::Command;

/// The real-time flight services (SCHED_FIFO units).
const SERVICES: [&str; 5] = ["haptic", "laser", "avoidance", "trajectory", "controller"];
/// The WiFi link units (the limits for the SCHED_FIFO priority the link
/// sets itself, after the network is online).
const LINKS: [(&str, &str); 2] = [("gs-link", "ground"), ("uav-link", "vehicle")];
/// The vehicle's supervisor in systemd mode.
const SUPERVISOR: &str = "haptop-supervisor.service";
/// Every unit of each host, as `haptop config units --profile` writes them.
const VEHICLE_UNITS: [&str; 7] = [
    "haptop-supervisor.service",
    "haptop@avoidance.service",
    "haptop@controller.service",
    "haptop@laser.service",
    "haptop@recorder.service",
    "haptop@trajectory.service",
    "haptop@uav-link.service",
];
const GROUND_UNITS: [&str; 2] = ["haptop@gs-link.service", "haptop@haptic.service"];

fn deploy() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../deploy")
}

fn tmp(tag: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("haptop-systemd-{tag}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn units_and_targets() -> Vec<PathBuf> {
    let mut v: Vec<PathBuf> = std::fs::read_dir(deploy())
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| {
            p.extension()
                .is_some_and(|e| e == "service" || e == "target")
        })
        .collect();
    v.sort();
    v
}

/// `systemd-analyze verify` on `files` run in `dir`: (exit ok, its output).
/// `verify` exits 0 even on unparsable settings (it only warns), so every
/// line it prints counts as a failure too.
fn verify(dir: &Path, files: &[String]) -> (bool, String) {
    let out = Command::new("systemd-analyze")
        .arg("verify")
        .args(files)
        .current_dir(dir)
        .output()
        .expect("systemd-analyze not found: install the Debian package `systemd`");
    let text = format!(
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    (out.status.success() && text.trim().is_empty(), text)
}

/// Copies the units and targets into a fresh directory with the ExecStart
/// paths pointed at the built binaries (`verify` requires them to exist).
fn staged_units(tag: &str) -> (PathBuf, Vec<String>) {
    let dir = tmp(tag);
    let bins = format!("{}/", bin_dir().display());
    let mut names = Vec::new();
    for p in units_and_targets() {
        let name = p.file_name().unwrap().to_string_lossy().to_string();
        let text = std::fs::read_to_string(&p)
            .unwrap()
            .replace("/usr/local/bin/", &bins);
        std::fs::write(dir.join(&name), text).unwrap();
        names.push(name);
    }
    (dir, names)
}

#[test]
fn systemd_analyze_verify_passes_on_every_unit_and_target() {
    let (dir, names) = staged_units("verify");
    assert!(
        names.iter().filter(|n| n.ends_with(".service")).count()
            == VEHICLE_UNITS.len() + GROUND_UNITS.len()
            && names.iter().any(|n| n == "haptop.target")
            && names.iter().any(|n| n == "haptop-vehicle.target")
            && names.iter().any(|n| n == "haptop-ground.target"),
        "{names:?}"
    );
    let (ok, text) = verify(&dir, &names);
    assert!(ok, "systemd-analyze verify {names:?}:\n{text}");

    // The check can fail: a misspelt setting is caught.
    let bad = std::fs::read_to_string(dir.join("haptop@avoidance.service"))
        .unwrap()
        .replace("Type=notify", "Type=notifyy");
    std::fs::write(dir.join("haptop@bad.service"), bad).unwrap();
    let (ok, text) = verify(&dir, &["haptop@bad.service".into()]);
    assert!(!ok && text.contains("notifyy"), "{text}");

    // Where install.sh has put the binaries, the committed files verify as
    // they are (`systemd-analyze verify deploy/*.service deploy/*.target`).
    if SERVICES
        .iter()
        .chain(LINKS.iter().map(|(n, _)| n))
        .all(|s| Path::new(&format!("/usr/local/bin/haptop-{s}")).exists())
        && Path::new("/usr/local/bin/haptop").exists()
    {
        let files: Vec<String> = units_and_targets()
            .iter()
            .map(|p| p.display().to_string())
            .collect();
        let (ok, text) = verify(&deploy(), &files);
        assert!(ok, "{text}");
    }
    let _ = std::fs::remove_dir_all(&dir);
}

fn sorted_files(dir: &Path, ext: &str) -> Vec<String> {
    let mut v: Vec<String> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().to_string())
        .filter(|n| n.ends_with(ext))
        .collect();
    v.sort();
    v
}

#[test]
fn committed_units_are_what_the_schema_generates() {
    let dir = tmp("gen");
    let st = Command::new(haptop())
        .args(["config", "units"])
        .arg(&dir)
        .output()
        .unwrap();
    assert!(st.status.success(), "{st:?}");
    let generated = sorted_files(&dir, ".service");
    assert_eq!(
        generated,
        sorted_files(&deploy(), ".service"),
        "deploy/*.service are not the units `haptop config units` writes"
    );
    for name in &generated {
        let want = std::fs::read_to_string(dir.join(name)).unwrap();
        let have = std::fs::read_to_string(deploy().join(name)).unwrap();
        assert_eq!(
            have, want,
            "deploy/{name} differs from `haptop config units`: regenerate it"
        );
    }
    // Per host: exactly that host's units, and its target wants them all.
    for (profile, want) in [
        ("vehicle", &VEHICLE_UNITS[..]),
        ("ground", &GROUND_UNITS[..]),
    ] {
        let d = tmp(&format!("gen-{profile}"));
        let st = Command::new(haptop())
            .args(["config", "units"])
            .arg(&d)
            .args(["--profile", profile])
            .output()
            .unwrap();
        assert!(st.status.success(), "{st:?}");
        assert_eq!(sorted_files(&d, ".service"), want, "{profile}");
        let target =
            std::fs::read_to_string(deploy().join(format!("haptop-{profile}.target"))).unwrap();
        let mut wants: Vec<String> = setting(&target, "Wants")
            .iter()
            .flat_map(|l| l.split_whitespace().map(str::to_string).collect::<Vec<_>>())
            .collect();
        wants.sort();
        assert_eq!(wants, want, "haptop-{profile}.target Wants=");
        let _ = std::fs::remove_dir_all(&d);
    }
    let _ = std::fs::remove_dir_all(&dir);
}

fn setting(unit: &str, key: &str) -> Vec<String> {
    unit.lines()
        .filter_map(|l| l.strip_prefix(&format!("{key}=")))
        .map(str::to_string)
        .collect()
}

#[test]
fn units_carry_the_real_time_contract_and_the_iceoryx2_settings() {
    let mut prio = Vec::new();
    for s in SERVICES {
        let u = std::fs::read_to_string(deploy().join(format!("haptop@{s}.service"))).unwrap();
        let one = |k: &str| {
            let v = setting(&u, k);
            assert_eq!(v.len(), 1, "{s}: {k}= {v:?}");
            v[0].clone()
        };
        assert_eq!(one("Type"), "notify", "{s}");
        assert_eq!(one("Restart"), "on-failure", "{s}");
        assert_eq!(one("RemoveIPC"), "no", "{s}");
        assert_eq!(one("User"), "haptop", "{s}");
        assert_eq!(one("CPUSchedulingPolicy"), "fifo", "{s}");
        assert_eq!(one("LimitMEMLOCK"), "infinity", "{s}");
        assert!(setting(&u, "DynamicUser").is_empty(), "{s}");
        assert!(
            setting(&u, "PrivateTmp").iter().all(|v| v == "no"),
            "{s}: PrivateTmp hides /tmp/iceoryx2"
        );
        for k in [
            "StartLimitIntervalSec",
            "StartLimitBurst",
            "CPUAffinity",
            "LimitRTPRIO",
        ] {
            one(k);
        }
        let wd = one("WatchdogSec");
        let ms: u64 = wd.strip_suffix("ms").unwrap().parse().unwrap();
        assert!((100..=600_000).contains(&ms), "{s}: WatchdogSec={wd}");
        let p: u32 = one("CPUSchedulingPriority").parse().unwrap();
        assert!((1..=99).contains(&p), "{s}");
        assert!(one("LimitRTPRIO").parse::<u32>().unwrap() >= p, "{s}");
        assert!(one("ExecStart").starts_with(&format!("/usr/local/bin/haptop-{s} ")));
        prio.push((s, p));
    }
    let haptic = prio[0].1;
    assert!(
        prio[1..].iter().all(|(_, p)| *p < haptic),
        "haptic must be the highest priority: {prio:?}"
    );
    // The links: they set their own priority (the unit grants the limits),
    // after the network is online.
    for (s, side) in LINKS {
        let u = std::fs::read_to_string(deploy().join(format!("haptop@{s}.service"))).unwrap();
        let one = |k: &str| {
            let v = setting(&u, k);
            assert_eq!(v.len(), 1, "{s}: {k}= {v:?}");
            v[0].clone()
        };
        assert_eq!(one("Type"), "notify", "{s}");
        assert_eq!(one("Restart"), "on-failure", "{s}");
        assert_eq!(one("RemoveIPC"), "no", "{s}");
        assert_eq!(one("User"), "haptop", "{s}");
        assert_eq!(one("After"), "network-online.target", "{s}");
        assert_eq!(one("Wants"), "network-online.target", "{s}");
        let want = ipc_types::service_by_name(s).unwrap().1.rt_priority;
        assert_eq!(one("LimitRTPRIO"), want.to_string(), "{s}");
        assert_eq!(one("LimitMEMLOCK"), "infinity", "{s}");
        assert!(
            setting(&u, "CPUSchedulingPolicy").is_empty(),
            "{s}: the link sets SCHED_FIFO itself, before Zenoh starts its threads"
        );
        let ms: u64 = one("WatchdogSec")
            .strip_suffix("ms")
            .unwrap()
            .parse()
            .unwrap();
        assert!((100..=600_000).contains(&ms), "{s}");
        assert_eq!(
            one("ExecStart"),
            format!(
                "/usr/local/bin/haptop-{s} --config /etc/haptop/{side}.toml --domain ${{HAPTOP_DOMAIN}}"
            )
        );
        assert_eq!(one("WantedBy"), format!("haptop-{side}.target"));
    }
    // The supervisor: real time between the vehicle loops and haptic, never
    // given up on.
    let u = std::fs::read_to_string(deploy().join(SUPERVISOR)).unwrap();
    let one = |k: &str| {
        let v = setting(&u, k);
        assert_eq!(v.len(), 1, "supervisor: {k}= {v:?}");
        v[0].clone()
    };
    assert_eq!(one("Type"), "notify");
    assert_eq!(one("Restart"), "always");
    assert_eq!(one("StartLimitIntervalSec"), "0");
    assert_eq!(one("CPUSchedulingPolicy"), "fifo");
    assert_eq!(one("User"), "haptop");
    assert_eq!(one("RemoveIPC"), "no");
    let sp: u32 = one("CPUSchedulingPriority").parse().unwrap();
    assert!(
        prio[1..].iter().all(|(_, p)| *p < sp) && sp < haptic,
        "supervisor priority {sp}: {prio:?}"
    );
    let cpu = one("CPUAffinity");
    for s in &SERVICES[1..] {
        let v = std::fs::read_to_string(deploy().join(format!("haptop@{s}.service"))).unwrap();
        assert_ne!(
            setting(&v, "CPUAffinity"),
            std::slice::from_ref(&cpu),
            "{s} shares the supervisor's CPU"
        );
    }
    let wd = one("WatchdogSec");
    assert!(wd.ends_with("ms"), "{wd}");
    assert_eq!(
        one("ExecStart"),
        "/usr/local/bin/haptop monitor --domain ${HAPTOP_DOMAIN} --services laser,avoidance,trajectory,controller,uav-link --laser true"
    );
    let laser = std::fs::read_to_string(deploy().join("haptop@laser.service")).unwrap();
    assert!(laser.contains("--device /dev/hokuyo"), "{laser}");
    // The recorder: the non-real-time unit (Nice=, no SCHED_FIFO).
    let u = std::fs::read_to_string(deploy().join("haptop@recorder.service")).unwrap();
    let one = |k: &str| {
        let v = setting(&u, k);
        assert_eq!(v.len(), 1, "recorder: {k}= {v:?}");
        v[0].clone()
    };
    assert_eq!(one("Type"), "notify");
    assert_eq!(one("Restart"), "on-failure");
    assert_eq!(one("User"), "haptop");
    assert_eq!(one("RemoveIPC"), "no");
    assert!(one("Nice").parse::<i32>().unwrap() > 0);
    assert!(setting(&u, "CPUSchedulingPolicy").is_empty() && setting(&u, "LimitRTPRIO").is_empty());
    assert!(one("ExecStart").starts_with(
        "/usr/local/bin/haptop-recorder --domain ${HAPTOP_DOMAIN} --out /var/lib/haptop/recordings"
    ));
    assert_eq!(one("WantedBy"), "haptop-vehicle.target");
    let rules = std::fs::read_to_string(deploy().join("99-haptop.rules")).unwrap();
    assert!(rules.contains("SYMLINK+=\"hokuyo\"") && rules.contains("SYMLINK+=\"autopilot\""));
}

#[test]
fn host_configurations_check_and_are_what_config_show_prints() {
    for profile in ["vehicle", "ground"] {
        let file = deploy().join(format!("{profile}.toml"));
        let out = Command::new(haptop())
            .args(["config", "check"])
            .arg(&file)
            .output()
            .unwrap();
        assert!(out.status.success(), "{profile}: {out:?}");
        let show = Command::new(haptop())
            .args(["config", "show", "--profile", profile])
            .output()
            .unwrap();
        assert!(show.status.success());
        assert_eq!(
            std::fs::read_to_string(&file).unwrap(),
            String::from_utf8(show.stdout).unwrap(),
            "deploy/{profile}.toml differs from `haptop config show --profile {profile}`"
        );
    }
}

#[test]
fn config_check_rejects_a_bad_file_with_exit_1_and_file_line() {
    let dir = tmp("check");
    let f = dir.join("bad.toml");
    std::fs::write(&f, "[avoidance]\nd_star_m = 1.5\neps_m = -0.1\n").unwrap();
    let out = Command::new(haptop())
        .args(["config", "check"])
        .arg(&f)
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(1), "{out:?}");
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains(&format!(
            "{}:3:9: eps_m = -0.1: must be in (0, 20] m",
            f.display()
        )),
        "{err}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

fn mode(p: &Path) -> u32 {
    use std::os::unix::fs::PermissionsExt;
    std::fs::metadata(p)
        .unwrap_or_else(|e| panic!("{}: {e}", p.display()))
        .permissions()
        .mode()
        & 0o7777
}

fn install(profile: &str, root: &Path, extra: &[&str]) -> std::process::Output {
    Command::new("sh")
        .arg(deploy().join("install.sh"))
        .arg(profile)
        .args(extra)
        .env("DESTDIR", root)
        .env("BIN_DIR", bin_dir())
        .env("NO_SYSTEMCTL", "1")
        .output()
        .unwrap()
}

#[test]
fn install_sh_stages_binaries_units_config_and_rules() {
    let root = tmp("install");
    for (profile, units) in [
        ("vehicle", &VEHICLE_UNITS[..]),
        ("ground", &GROUND_UNITS[..]),
    ] {
        let out = install(profile, &root, &[]);
        assert!(out.status.success(), "install.sh {profile}: {out:?}");
        for u in units {
            assert!(
                root.join(format!("etc/systemd/system/{u}")).is_file(),
                "{u}"
            );
            if let Some(s) = u
                .strip_prefix("haptop@")
                .and_then(|s| s.strip_suffix(".service"))
            {
                assert!(
                    root.join(format!("usr/local/bin/haptop-{s}")).is_file(),
                    "{s}"
                );
            }
        }
        assert!(root
            .join(format!("etc/systemd/system/haptop-{profile}.target"))
            .is_file());
        assert!(root.join(format!("etc/haptop/{profile}.toml")).is_file());
        // No credentials yet: the operator is told how to make them.
        let text = String::from_utf8_lossy(&out.stdout);
        assert!(text.contains("haptop keys --out"), "{text}");
    }
    // Staging both hosts into one root installs both hosts' units.
    assert!(root
        .join("etc/systemd/system/haptop@haptic.service")
        .is_file());
    assert!(root.join("etc/udev/rules.d/99-haptop.rules").is_file());
    assert!(root.join("usr/local/bin/haptop").is_file());
    assert_eq!(mode(&root.join("etc/haptop/keys")), 0o700);
    // A usage error is refused.
    for bad in [
        &["moon"][..],
        &["vehicle", "--frobnicate"][..],
        &["ground", "--san"][..],
    ] {
        let out = Command::new("sh")
            .arg(deploy().join("install.sh"))
            .args(bad)
            .output()
            .unwrap();
        assert_eq!(out.status.code(), Some(2), "{bad:?}");
    }
    let _ = std::fs::remove_dir_all(&root);
}

#[test]
fn install_sh_generate_keys_installs_this_hosts_credentials_and_sets_the_others_aside() {
    for (profile, me, peer) in [("vehicle", "uav", "gs"), ("ground", "gs", "uav")] {
        let root = tmp(&format!("keys-{profile}"));
        let out = install(
            profile,
            &root,
            &["--generate-keys", "--san", "192.168.1.20"],
        );
        assert!(out.status.success(), "install.sh {profile}: {out:?}");
        let keys = root.join("etc/haptop/keys");
        assert_eq!(mode(&keys), 0o700);
        assert_eq!(mode(&keys.join(format!("{me}.key"))), 0o600);
        assert_eq!(mode(&keys.join(format!("{me}.pem"))), 0o644);
        assert!(keys.join("ca.pem").is_file());
        assert!(
            !keys.join(format!("{peer}.key")).exists(),
            "{profile}: the peer's key stays out"
        );
        let other = if profile == "vehicle" {
            "ground"
        } else {
            "vehicle"
        };
        let aside = root.join(format!("root/haptop-keys-for-{other}"));
        assert_eq!(mode(&aside), 0o700);
        assert_eq!(mode(&aside.join(format!("{peer}.key"))), 0o600);
        assert!(aside.join("ca.pem").is_file() && aside.join(format!("{peer}.pem")).is_file());
        let text = String::from_utf8_lossy(&out.stdout);
        assert!(text.contains("scp "), "{text}");
        // A second run refuses to replace them.
        let again = install(profile, &root, &["--generate-keys"]);
        assert_eq!(again.status.code(), Some(1), "{again:?}");
        let _ = std::fs::remove_dir_all(&root);
    }
}
