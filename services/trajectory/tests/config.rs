//! `haptop-trajectory --config FILE`: its `[trajectory]` section of the
//! host file, each error class refused with its `file:line:col` message.

haptop_config_schema::config_binary_tests!(
    bin: env!("CARGO_BIN_EXE_haptop-trajectory"),
    section: "trajectory", key: "v_max_mps", col: "13",
    value: "1.5", wrong: "\"fast\"", expected: "a float (m/s)",
    out: "25.0", range: "(0, 20] m/s", allowed: "v_max_mps, a_max_mps2, k_p_per_s2",
);
