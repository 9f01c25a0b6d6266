//! What the fuzz targets share: the checks that must hold for any input.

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

/// Splits `data` into chunks at the cut points its first bytes give (how a serial link's
/// reads cut a stream anywhere).
pub fn chunks(data: &[u8]) -> Vec<&[u8]> {
    let Some((&n, rest)) = data.split_first() else {
        return vec![];
    };
    let cuts = (n % 8) as usize;
    let (seeds, body) = rest.split_at(cuts.min(rest.len()));
    let mut points: Vec<usize> = seeds.iter().map(|&s| s as usize * body.len() / 256).collect();
    points.push(body.len());
    points.sort();
    let mut out = Vec::new();
    let mut at = 0;
    for p in points {
        out.push(&body[at..p]);
        at = p;
    }
    out
}

/// For targets whose code under test catches a dependency's panic (zune-jpeg 0.4 asserts on
/// some malformed JPEGs; the camera and `sar detect` turn that into an error): libFuzzer's
/// hook would abort before the catch, so this replaces it with a silent one. A panic that
/// nothing catches still unwinds into libfuzzer-sys, which aborts and reports it.
pub fn let_caught_panics_be() {
    static ONCE: std::sync::Once = std::sync::Once::new();
    ONCE.call_once(|| std::panic::set_hook(Box::new(|_| {})));
}

/// A model as one input: `[param length: 2 bytes][param][metadata length: 1 byte][metadata][bin]`,
/// split into (param, metadata, bin), whatever the bytes.
pub fn model_parts(data: &[u8]) -> Option<(&[u8], &[u8], &[u8])> {
    if data.len() < 3 {
        return None;
    }
    let n = (u16::from_le_bytes([data[0], data[1]]) as usize).min(data.len() - 2);
    let (param, rest) = data[2..].split_at(n);
    let (meta, bin) = match rest.split_first() {
        Some((&m, rest)) => rest.split_at((m as usize).min(rest.len())),
        None => (&[][..], &[][..]),
    };
    Some((param, meta, bin))
}
