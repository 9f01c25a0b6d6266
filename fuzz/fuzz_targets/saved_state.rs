//! The files a power cut leaves: the tracker's journal and the planner's progress, decoded
//! as at start and handed to the pipeline and the mission, which then run a step.
#![no_main]
use libfuzzer_sys::fuzz_target;
use sar_interfaces::config::{PlannerConfig, TrackerConfig};
use sar_interfaces::messages::VehicleState;
use sar_interfaces::scenario::Scenario;

fuzz_target!(|data: &[u8]| {
    let Some((&which, bytes)) = data.split_first() else {
        return;
    };
    if which % 2 == 0 {
        if let Ok(Ok(tracks)) = sar_interfaces::state::decode::<Vec<sar_tracker::tracks::Track>>(bytes, "m") {
            let mut p = sar_tracker::pipeline::Pipeline::new(
                TrackerConfig::default(),
                &["person_lying".to_string(), "person_standing".to_string()],
                69.0,
                0.0,
            );
            p.restore(tracks);
            let _ = p.snapshot(1, 1);
        }
    } else if let Ok(Ok(progress)) =
        sar_interfaces::state::decode::<sar_planner::mission::Progress>(bytes, "m")
    {
        let mut m = sar_planner::mission::Mission::new(
            &Scenario::paper_default(),
            PlannerConfig::default(),
            &Default::default(),
            progress,
        );
        m.on_vehicle(&VehicleState::default());
        let _ = m.step();
        let _ = m.status();
    }
});
