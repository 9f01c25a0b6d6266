//! One UDP datagram per chunk through the datagram decoder and the telemetry folding: the
//! byte accounting holds (nothing is kept between datagrams) and the state stays finite.
#![no_main]
use libfuzzer_sys::fuzz_target;
use sar_mavlink::codec::Decoder;
use sar_px4_bridge::vehicle_state::VehicleStateTracker;

fuzz_target!(|data: &[u8]| {
    let mut decoder = Decoder::datagram();
    let mut telemetry = VehicleStateTracker::new(1, 1, 3.0, 1_000_000_000);
    for (k, datagram) in sar_fuzz_inputs::chunks(data).into_iter().enumerate() {
        for (header, msg) in decoder.decode(datagram) {
            if sar_px4_bridge::vehicle_state::implausible(&msg).is_err() {
                continue;
            }
            telemetry.apply(
                header.system_id as u32,
                header.component_id,
                &msg,
                k as u64 * 20_000_000,
            );
            sar_fuzz::assert_state_finite(&telemetry.state);
        }
        let s = decoder.stats;
        assert_eq!(decoder.pending_bytes(), 0);
        assert_eq!(s.bytes_in, s.frame_bytes + s.garbage_bytes, "{s:?}");
    }
});
