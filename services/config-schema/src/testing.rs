//! Tests of a service binary's `--config` (used from each service's
//! `tests/`): [`config_binary_tests!`] generates one test per error class.

use std::path::PathBuf;
use std::process::Command;

/// What one run of the binary gave.
#[derive(Debug)]
pub struct Run {
    pub code: Option<i32>,
    pub stdout: String,
    pub stderr: String,
    /// The configuration file as the messages name it.
    pub file: String,
}

/// Writes `text` to a fresh file and runs `bin --config FILE --print-config
/// ARGS...`.
pub fn run(bin: &str, tag: &str, text: &str, args: &[&str]) -> Run {
    let name = std::path::Path::new(bin)
        .file_name()
        .map_or("bin".into(), |n| n.to_string_lossy().to_string());
    let file: PathBuf = std::env::temp_dir().join(format!(
        "haptop-config-test-{name}-{tag}-{}.toml",
        std::process::id()
    ));
    std::fs::write(&file, text).expect("writing the test file");
    let out = Command::new(bin)
        .arg("--config")
        .arg(&file)
        .arg("--print-config")
        .args(args)
        .output()
        .expect("running the binary");
    let _ = std::fs::remove_file(&file);
    Run {
        code: out.status.code(),
        stdout: String::from_utf8_lossy(&out.stdout).into_owned(),
        stderr: String::from_utf8_lossy(&out.stderr).into_owned(),
        file: file.display().to_string(),
    }
}

/// The run succeeded and printed `line` as a line of its TOML.
pub fn assert_prints(r: &Run, line: &str) {
    assert_eq!(r.code, Some(0), "{r:?}");
    assert!(r.stdout.lines().any(|l| l == line), "no {line:?} in {r:?}");
}

/// The run was refused (exit 1, nothing printed, no panic) with exactly one
/// line `FILE:<at>: <message...>` on stderr, `message` its beginning.
pub fn assert_refused(r: &Run, at: &str, message: &str) {
    assert_eq!(r.code, Some(1), "{r:?}");
    assert!(r.stdout.is_empty(), "{r:?}");
    assert!(!r.stderr.contains("panicked"), "{r:?}");
    let lines: Vec<&str> = r.stderr.lines().collect();
    assert_eq!(lines.len(), 1, "{r:?}");
    let want = format!("{}:{at}: {message}", r.file);
    assert!(
        lines[0].starts_with(&want),
        "want {want:?}\n got {:?}",
        lines[0]
    );
}

/// The five tests of a service binary's `--config`: (a) a valid file
/// changing one parameter is what `--print-config` shows (keys of sections
/// the service does not own are left to `haptop config check`); (b) an
/// unknown key of its section, (c) a wrong type, (d) an out-of-range value
/// and (e) malformed TOML are refused with the `file:line:col` message
/// naming the allowed keys, the type or the range.
///
/// `key = value` must be a valid change of parameter `key` of `section`
/// (the file's line 2, the value at column `col`), `wrong` a value of the
/// wrong type (`expected` the message's type and unit), `out` an
/// out-of-range value (`range` the message's range and unit); `allowed`
/// the beginning of the section's list of keys.
#[macro_export]
macro_rules! config_binary_tests {
    (bin: $bin:expr, section: $sec:literal, key: $key:literal, col: $col:literal,
     value: $val:literal, wrong: $wrong:literal, expected: $exp:literal,
     out: $out:literal, range: $range:literal, allowed: $allowed:literal $(,)?) => {
        #[test]
        fn config_a_a_valid_file_is_what_print_config_shows() {
            let text = concat!(
                "[",
                $sec,
                "]\n",
                $key,
                " = ",
                $val,
                "\n[domains]\nnot_mine_s = 1\n"
            );
            let r = $crate::testing::run($bin, "valid", text, &[]);
            $crate::testing::assert_prints(&r, concat!($key, " = ", $val));
            // The printed configuration is itself a valid file, with the change.
            let again = $crate::testing::run($bin, "again", &r.stdout, &[]);
            assert_eq!(
                again.stdout.lines().skip(2).collect::<Vec<_>>(),
                r.stdout.lines().skip(2).collect::<Vec<_>>()
            );
        }

        #[test]
        fn config_b_an_unknown_key_is_refused_with_the_allowed_keys() {
            let text = concat!("[", $sec, "]\n\nnot_a_key_m = 1.0\n");
            let r = $crate::testing::run($bin, "unknown", text, &[]);
            $crate::testing::assert_refused(
                &r,
                "3:1",
                concat!(
                    "unknown key [",
                    $sec,
                    "] not_a_key_m; allowed keys: ",
                    $allowed
                ),
            );
        }

        #[test]
        fn config_c_a_wrong_type_is_refused_with_the_expected_type() {
            let text = concat!("[", $sec, "]\n", $key, " = ", $wrong, "\n");
            let r = $crate::testing::run($bin, "type", text, &[]);
            $crate::testing::assert_refused(
                &r,
                concat!("2:", $col),
                concat!($key, " = ", $wrong, ": wrong type: expected ", $exp),
            );
        }

        #[test]
        fn config_d_an_out_of_range_value_is_refused_with_the_range() {
            let text = concat!("[", $sec, "]\n", $key, " = ", $out, "\n");
            let r = $crate::testing::run($bin, "range", text, &[]);
            $crate::testing::assert_refused(
                &r,
                concat!("2:", $col),
                concat!($key, " = ", $out, ": must be in ", $range),
            );
        }

        #[test]
        fn config_e_malformed_toml_is_refused_with_its_position() {
            let text = concat!("[", $sec, "]\n", $key, " = = ", $val, "\n");
            let r = $crate::testing::run($bin, "malformed", text, &[]);
            $crate::testing::assert_refused(&r, concat!("2:", $col), "malformed configuration: ");
        }
    };
}
