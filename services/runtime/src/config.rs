//! A service's parameters from the host file (`--config FILE`).
//!
//! The service passes its [`Schema`]: its own sections' rows (declared next
//! to its parameter structs) and their `validate()` checks. [`load`] applies
//! the file over the compiled-in defaults with the same loader and messages
//! as `haptop config check`, so a service refuses a bad file with the same
//! `file:line:col: message` lines. Read once at start: nothing here runs on
//! the real-time path.

use haptop_config_schema::{ConfigError, Document, Schema};
use std::path::Path;
use std::process::ExitCode;

/// `default` overlaid by `schema`'s sections of `file` (when given), then
/// checked: an unreadable or malformed file, an unknown section, an unknown
/// key in a section the service owns, a wrong type, an out-of-range value
/// or a failed cross-field check is an error (every problem, in file order).
pub fn load<R>(schema: &Schema<R>, default: R, file: Option<&Path>) -> Result<R, ConfigError> {
    let mut value = default;
    let doc = match file {
        Some(f) => Document::read(f)?,
        // The defaults get the same cross-field checks.
        None => Document::parse("(compiled-in defaults)", "")?,
    };
    schema.load(&doc, &mut value)?;
    Ok(value)
}

/// The effective parameters of `haptop-<name>` as TOML (what
/// `--print-config` prints): a header naming the source, then each key
/// with its description, unit, range and, where it differs, the default.
/// The text is a valid host file for this service.
pub fn render<R>(
    name: &str,
    schema: &Schema<R>,
    params: &R,
    defaults: &R,
    file: Option<&Path>,
) -> String {
    let mut out = format!(
        "# haptop-{name}: effective parameters ({}).\n# Every key ends in its unit; `haptop config show` prints the whole host.\n",
        match file {
            Some(f) => format!("the compiled-in defaults, overlaid by {} and the command line", f.display()),
            None => "the compiled-in defaults and the command line".to_string(),
        }
    );
    schema.render(&mut out, params, defaults, |_| true);
    out
}

/// [`load`] for a `main`: an error is printed (its `file:line:col` lines,
/// nothing else) and becomes exit code 1.
pub fn load_or_exit<R>(schema: &Schema<R>, default: R, file: Option<&Path>) -> Result<R, ExitCode> {
    load(schema, default, file).map_err(|e| {
        eprintln!("{e}");
        ExitCode::from(1)
    })
}

/// `--print-config`: prints [`render`] on stdout; exit code 0.
pub fn print<R>(
    name: &str,
    schema: &Schema<R>,
    params: &R,
    defaults: &R,
    file: Option<&Path>,
) -> ExitCode {
    print!("{}", render(name, schema, params, defaults, file));
    ExitCode::SUCCESS
}
