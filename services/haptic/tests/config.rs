//! `haptop-haptic --config FILE`: its `[haptic]` section of the host file,
//! each error class refused with its `file:line:col` message.

haptop_config_schema::config_binary_tests!(
    bin: env!("CARGO_BIN_EXE_haptop-haptic"),
    section: "haptic", key: "k_ob_npm", col: "12",
    value: "1500.0", wrong: "\"stiff\"", expected: "a float (N/m)",
    out: "30000.0", range: "(0, 20000] N/m", allowed: "r_star_m, k_m_mpm, k_v_per_s",
);
