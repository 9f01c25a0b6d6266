//! What the fuzz targets share: the checks that must hold for any input. How an input's
//! bytes become a case is in `sar_fuzz_inputs` (the regression tests replay with it).

use sar_interfaces::messages::VehicleState;

/// The bridge publishes this state: nothing in it may be NaN or infinite.
pub fn assert_state_finite(s: &VehicleState) {
    let values = [
        s.position_ned.north,
        s.position_ned.east,
        s.position_ned.down,
        s.velocity_ned.north,
        s.velocity_ned.east,
        s.velocity_ned.down,
        s.position_geo.lat_deg,
        s.position_geo.lon_deg,
        s.position_geo.alt_m,
        s.home.lat_deg,
        s.home.lon_deg,
        s.home.alt_m,
        s.attitude.w,
        s.attitude.x,
        s.attitude.y,
        s.attitude.z,
        s.battery_percent as f64,
        s.battery_voltage as f64,
    ];
    assert!(
        values.iter().all(|v| v.is_finite()),
        "a non-finite value in the published state: {s:?}"
    );
}

/// For targets whose code under test catches a dependency's panic (zune-jpeg 0.4 asserts on
/// some malformed JPEGs; the camera and `sar detect` turn that into an error): libFuzzer's
/// hook would abort before the catch, so this replaces it with a silent one. A panic that
/// nothing catches still unwinds into libfuzzer-sys, which aborts and reports it.
pub fn let_caught_panics_be() {
    static ONCE: std::sync::Once = std::sync::Once::new();
    ONCE.call_once(|| std::panic::set_hook(Box::new(|_| {})));
}
