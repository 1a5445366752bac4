//! `haptop-uav-link`: the vehicle end of the WiFi link (see the `link` crate).

fn main() -> std::process::ExitCode {
    link::shell::uav_main()
}
