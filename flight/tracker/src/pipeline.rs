//! The tracker as the process and a replay run it: vehicle states fill the pose history,
//! each detections message is located at its capture time and fed to the tracks, planner
//! reports mark ROIs visited, and snapshots are built for publishing.
//!
//! Ground-contact point: the box centre for the classes in `centre_contact_class_ids`
//! (a body lying on the ground, or a standing person seen from above: head and shoulders
//! over the feet), else the bottom centre (a standing person seen by a pitched camera: the
//! feet touch the ground; the box centre is the chest and its ray lands too far away).

use crate::projection::{Camera, FlatGround, PoseHistory, ProjectionNoise, Terrain, project_with_covariance};
use crate::tracks::{FrameOutcome, Measurement, Track, Tracker};
use sar_interfaces::Vector;
use sar_interfaces::config::TrackerConfig;
use sar_interfaces::geo::LocalFrame;
use sar_interfaces::messages::{
    Detections, GeoPoint, MAX_ROIS, Ned, PlannerStatus, Roi, RoiArray, RoiState, VehicleState,
};
use std::collections::VecDeque;

pub struct Pipeline {
    cfg: TrackerConfig,
    /// Bus class ids whose ground contact is the box centre.
    centre_contact: Vec<u32>,
    hfov_deg: f64,
    mount_pitch_deg: f64,
    camera: Option<(u32, u32, Camera)>,
    pub history: PoseHistory,
    pub tracker: Tracker,
    terrain: Box<dyn Terrain + Send>,
    home: Option<GeoPoint>,
    /// Frames whose capture time the vehicle states do not reach yet: each waits for a
    /// state at or after its stamp, then is located by interpolation (bounded: past
    /// MAX_WAITING the oldest is given up, counted as unlocated).
    waiting: VecDeque<Detections>,
    /// Detections that could not be located (no pose for their capture time, ray above
    /// the horizon): counted, not used.
    pub unlocated: u64,
    pub frames: u64,
}

/// Frames that may wait for their pose (about 3 s of camera frames at 10 FPS).
const MAX_WAITING: usize = 32;

impl Pipeline {
    /// `person_classes`: the detector's `inference.person_classes`, whose order numbers
    /// the classes on the bus.
    pub fn new(cfg: TrackerConfig, person_classes: &[String], hfov_deg: f64, mount_pitch_deg: f64) -> Self {
        Self {
            tracker: Tracker::new(cfg.clone()),
            centre_contact: cfg.centre_contact_ids(person_classes),
            cfg,
            hfov_deg,
            mount_pitch_deg,
            camera: None,
            history: PoseHistory::default(),
            terrain: Box::new(FlatGround),
            home: None,
            waiting: VecDeque::new(),
            unlocated: 0,
            frames: 0,
        }
    }

    fn noise(&self) -> ProjectionNoise {
        ProjectionNoise {
            pixel: self.cfg.pixel_sigma,
            tilt_rad: self.cfg.tilt_sigma_deg.to_radians(),
            yaw_rad: self.cfg.yaw_sigma_deg.to_radians(),
            horizontal_m: self.cfg.position_sigma_m,
            vertical_m: self.cfg.altitude_sigma_m,
        }
    }

    /// Takes a vehicle state; returns the outcomes of the frames that were waiting for it.
    pub fn on_vehicle_state(&mut self, s: &VehicleState) -> Vec<FrameOutcome> {
        if s.home_valid {
            self.home = Some(s.home);
        }
        self.history.push(s);
        self.locate_waiting()
    }

    /// Takes one frame's detections: located and tracked at once if the states reach its
    /// capture time, else kept until they do. Returns the outcomes of every frame that
    /// could be handled now, in arrival order.
    pub fn on_detections(&mut self, d: &Detections) -> Vec<FrameOutcome> {
        self.waiting.push_back(d.clone());
        if self.waiting.len() > MAX_WAITING
            && let Some(old) = self.waiting.pop_front()
        {
            self.unlocated += old.items.len() as u64;
        }
        self.locate_waiting()
    }

    /// Frames still waiting for their pose.
    pub fn waiting(&self) -> usize {
        self.waiting.len()
    }

    fn locate_waiting(&mut self) -> Vec<FrameOutcome> {
        let mut out = Vec::new();
        while let Some(d) = self.waiting.front() {
            if !self.history.reaches(d.capture_time_ns) {
                break;
            }
            let d = self.waiting.pop_front().expect("checked");
            if let Some(o) = self.locate(&d) {
                out.push(o);
            }
        }
        out
    }

    /// Locates and tracks one frame whose capture time the states reach; `None` if the
    /// history no longer goes back that far.
    fn locate(&mut self, d: &Detections) -> Option<FrameOutcome> {
        let Some(pose) = self.history.at(d.capture_time_ns) else {
            self.unlocated += d.items.len() as u64;
            return None;
        };
        let (w, h) = (d.image_width, d.image_height);
        let cam = match self.camera {
            Some((cw, ch, c)) if (cw, ch) == (w, h) => c,
            _ => {
                let c = Camera::new(w, h, self.hfov_deg, self.mount_pitch_deg);
                self.camera = Some((w, h, c));
                c
            }
        };
        let noise = self.noise();
        let mut measurements = Vec::new();
        for det in d.items.iter().filter(|det| det.score >= self.cfg.min_score) {
            let b = det.bbox;
            let u = ((b.x1 + b.x2) / 2.0) as f64;
            let v = if self.centre_contact.contains(&det.class_id) {
                (b.y1 + b.y2) as f64 / 2.0
            } else {
                b.y2 as f64
            };
            match project_with_covariance(&cam, &pose, u, v, &noise, self.terrain.as_ref()) {
                Some((p, c)) => measurements.push(Measurement {
                    position: p,
                    covariance: c,
                    score: det.score,
                    class_id: det.class_id,
                }),
                None => self.unlocated += 1,
            }
        }
        self.frames += 1;
        Some(self.tracker.frame(&cam, &pose, &measurements, d.capture_time_ns))
    }

    /// Marks what the planner serviced; true if anything changed.
    pub fn on_planner(&mut self, s: &PlannerStatus) -> bool {
        self.tracker.mark_visited(s.serviced_roi_ids.as_slice())
    }

    pub fn restore(&mut self, tracks: Vec<Track>) {
        self.tracker.restore(tracks);
    }

    /// The ROI snapshot: confirmed and visited ROIs, with WGS84 positions once home is known.
    pub fn snapshot(&self, stamp_ns: u64, revision: u64) -> RoiArray {
        let mut a = RoiArray {
            stamp_ns,
            revision,
            ..Default::default()
        };
        let frame = self.home.map(LocalFrame::new);
        for t in self.tracker.rois().take(MAX_ROIS) {
            let ned = Ned::new(
                t.position[0],
                t.position[1],
                self.terrain.ground_down(t.position[0], t.position[1]),
            );
            let _ = a.items.push(Roi {
                id: t.id,
                state: t.state,
                position_ned: ned,
                position_geo: frame.map(|f| f.to_geo(&ned)).unwrap_or_default(),
                covariance: t.covariance.map(|c| c as f32),
                confidence: t.confidence,
                class_id: t.class_id,
                hits: t.hits,
                first_seen_ns: t.first_seen_ns,
                last_seen_ns: t.last_seen_ns,
            });
        }
        a
    }

    /// Tracks to journal: everything that is an ROI.
    pub fn journal(&self) -> Vec<Track> {
        self.tracker.rois().cloned().collect()
    }

    /// What a journal must follow at once: which ROIs exist and their states (positions
    /// only refine and may be journalled later).
    pub fn journal_key(&self) -> Vec<(u32, RoiState)> {
        self.tracker.rois().map(|t| (t.id, t.state)).collect()
    }

    /// Tracks from a published snapshot (a restarted tracker catching up).
    pub fn tracks_from_snapshot(a: &RoiArray) -> Vec<Track> {
        a.items
            .iter()
            .map(|r| Track {
                id: r.id,
                state: r.state,
                position: [r.position_ned.north, r.position_ned.east],
                covariance: r.covariance.map(|c| c as f64),
                hits: r.hits,
                window: vec![],
                confidence: r.confidence,
                class_id: r.class_id,
                first_seen_ns: r.first_seen_ns,
                last_seen_ns: r.last_seen_ns,
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::projection::Pose as OpticsPose;
    use nalgebra::{UnitQuaternion, Vector3};
    use sar_interfaces::config::InferenceConfig;
    use sar_interfaces::messages::{BoundingBox, Detection, Quaternion};
    use sar_interfaces::optics::victim_box;
    use sar_interfaces::scenario::Victim;

    const MS: u64 = 1_000_000;

    fn state(t_ms: u64, north: f64, east: f64, yaw_deg: f64) -> VehicleState {
        let q = UnitQuaternion::from_euler_angles(0.0, 0.0, yaw_deg.to_radians());
        VehicleState {
            stamp_ns: t_ms * MS,
            position_ned: Ned::new(north, east, -40.0),
            attitude: Quaternion {
                w: q.w,
                x: q.i,
                y: q.j,
                z: q.k,
            },
            ..Default::default()
        }
    }

    /// The ghost's interleaving (the review's first suspect, reproduced): at a leg turn the
    /// vehicle yaws fast; a frame captured mid-turn arrives before the state of its capture
    /// time. Located with the last state before it ("close enough"), a victim at the image
    /// edge lands metres away and starts a second ROI; waiting for the next state and
    /// interpolating puts it where it is.
    #[test]
    fn a_frame_that_arrives_before_its_state_waits_and_is_not_located_with_the_previous_pose() {
        let victim = Victim {
            id: 1,
            position: [10.0, 20.0],
            heading_rad: 0.0,
            lying: true,
        };
        let cam = Camera::new(640, 480, 69.0, -90.0);
        // Turning 68° a second between a state at 1.0 s and one at 1.5 s; the frame is
        // captured at 1.25 s, heading 17° further than the state before it.
        let (before, after) = (state(1000, 0.0, 0.0, 0.0), state(1500, 2.5, 0.0, 34.0));
        let at_capture = OpticsPose {
            position: Vector3::new(1.25, 0.0, -40.0),
            attitude: UnitQuaternion::from_euler_angles(0.0, 0.0, 17f64.to_radians()),
        };
        let (b, class_id) = victim_box(&cam, &at_capture, &victim).expect("in view");
        let frame = |seq: u64| {
            let mut d = Detections {
                frame_sequence: seq,
                capture_time_ns: 1250 * MS,
                image_width: 640,
                image_height: 480,
                ..Default::default()
            };
            let _ = d.items.push(Detection {
                bbox: BoundingBox { ..b },
                class_id,
                score: 0.9,
            });
            d
        };
        let mut p = Pipeline::new(
            TrackerConfig::default(),
            &InferenceConfig::default().person_classes,
            69.0,
            -90.0,
        );
        assert!(p.on_vehicle_state(&before).is_empty());
        assert!(
            p.on_detections(&frame(0)).is_empty(),
            "no state reaches 1250 ms yet"
        );
        assert_eq!(p.waiting(), 1);
        let out = p.on_vehicle_state(&after);
        assert_eq!(out.len(), 1, "located once the next state came");
        let t = &p.tracker.tracks[0];
        let error = (t.position[0] - victim.position[0]).hypot(t.position[1] - victim.position[1]);
        assert!(error < 0.3, "located {error:.2} m off");
        // What the old lookup did: the previous pose, 17° off, puts it metres away,
        // outside the gate of the track it should have joined.
        let stale = crate::projection::project(
            &cam,
            &OpticsPose::from_state(&before),
            ((b.x1 + b.x2) / 2.0) as f64,
            ((b.y1 + b.y2) / 2.0) as f64,
            &FlatGround,
        )
        .unwrap();
        let stale_error = (stale[0] - victim.position[0]).hypot(stale[1] - victim.position[1]);
        assert!(stale_error > 4.0, "the stale pose is {stale_error:.2} m off");
    }
}
