//! A serial link's bytes, cut into reads anywhere, through the bridge's stream decoder and
//! the telemetry folding that follows it: the byte accounting holds and the state the
//! bridge would publish stays finite.
#![no_main]
use libfuzzer_sys::fuzz_target;
use sar_mavlink::codec::Decoder;
use sar_px4_bridge::vehicle_state::VehicleStateTracker;

fuzz_target!(|data: &[u8]| {
    let mut decoder = Decoder::stream();
    let mut telemetry = VehicleStateTracker::new(1, 1, 3.0, 1_000_000_000);
    let mut now = 0u64;
    for chunk in sar_fuzz_inputs::chunks(data) {
        now += 10_000_000;
        for (header, msg) in decoder.decode(chunk) {
            if sar_px4_bridge::vehicle_state::implausible(&msg).is_err() {
                continue;
            }
            telemetry.apply(header.system_id as u32, header.component_id, &msg, now);
            sar_fuzz::assert_state_finite(&telemetry.state);
        }
        let s = decoder.stats;
        assert_eq!(
            s.bytes_in,
            s.frame_bytes + s.garbage_bytes + decoder.pending_bytes() as u64,
            "{s:?}"
        );
    }
});
