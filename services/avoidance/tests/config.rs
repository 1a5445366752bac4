//! `haptop-avoidance --config FILE`: its `[avoidance]` section of the host
//! file, each error class refused with its `file:line:col` message.

haptop_config_schema::config_binary_tests!(
    bin: env!("CARGO_BIN_EXE_haptop-avoidance"),
    section: "avoidance", key: "d_star_m", col: "12",
    value: "1.8", wrong: "\"far\"", expected: "a float (m)",
    out: "25.0", range: "(0, 20] m", allowed: "d_star_m, d_crit_m, r_u_m, v_max_mps",
);

#[test]
fn config_cross_field_rules_are_refused_at_the_section() {
    let bin = env!("CARGO_BIN_EXE_haptop-avoidance");
    let r = haptop_config_schema::testing::run(bin, "cross", "[avoidance]\nd_crit_m = 1.6\n", &[]);
    haptop_config_schema::testing::assert_refused(&r, "1:2", "[avoidance]: ");
}
