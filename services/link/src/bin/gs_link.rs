//! `haptop-gs-link`: the ground end of the WiFi link (see the `link` crate).

fn main() -> std::process::ExitCode {
    link::shell::gs_main()
}
