//! How well a set of ROIs found a set of victims: the one scoring that `sar sim`, the
//! tracker's golden test and the mission benchmark share.
//!
//! Invariant: each ROI belongs to at most one victim, its nearest within the radius (an
//! ROI near no victim is a ghost); a victim is found when exactly one ROI belongs to it.

use sar_interfaces::messages::Roi;
use sar_interfaces::scenario::Victim;

/// The radius within which an ROI counts as locating a victim, m.
pub const MATCH_RADIUS_M: f64 = 8.0;

/// What [`score`] found, per victim and in total.
#[derive(Debug, Clone, PartialEq)]
pub struct Score {
    /// For each victim (in the order given), the ids of the ROIs that belong to it.
    pub per_victim: Vec<Vec<u32>>,
    /// For each victim found exactly once, the horizontal error of its ROI, m.
    pub error_m: Vec<Option<f64>>,
    /// Ids of ROIs that belong to no victim.
    pub ghosts: Vec<u32>,
}

impl Score {
    /// Victims with exactly one ROI.
    pub fn found(&self) -> usize {
        self.per_victim.iter().filter(|r| r.len() == 1).count()
    }

    /// Victims with more than one ROI.
    pub fn duplicated(&self) -> usize {
        self.per_victim.iter().filter(|r| r.len() > 1).count()
    }

    /// Victims with no ROI.
    pub fn missed(&self) -> usize {
        self.per_victim.iter().filter(|r| r.is_empty()).count()
    }

    /// Root-mean-square error of the victims found, m (`None` if none was).
    pub fn rms_error_m(&self) -> Option<f64> {
        let e: Vec<f64> = self.error_m.iter().flatten().copied().collect();
        (!e.is_empty()).then(|| (e.iter().map(|x| x * x).sum::<f64>() / e.len() as f64).sqrt())
    }
}

fn distance(r: &Roi, v: &Victim) -> f64 {
    (r.position_ned.north - v.position[0]).hypot(r.position_ned.east - v.position[1])
}

/// Scores `rois` against `victims` with [`Score`]'s rule, within `radius_m`.
pub fn score<'a>(victims: &[Victim], rois: impl IntoIterator<Item = &'a Roi>, radius_m: f64) -> Score {
    let mut per_victim = vec![Vec::new(); victims.len()];
    let mut error = vec![None; victims.len()];
    let mut ghosts = Vec::new();
    for r in rois {
        let owner = victims
            .iter()
            .enumerate()
            .map(|(i, v)| (i, distance(r, v)))
            .filter(|(_, d)| *d < radius_m)
            .min_by(|a, b| a.1.total_cmp(&b.1));
        match owner {
            Some((i, d)) => {
                per_victim[i].push(r.id);
                error[i] = Some(d);
            }
            None => ghosts.push(r.id),
        }
    }
    for (e, ids) in error.iter_mut().zip(&per_victim) {
        if ids.len() != 1 {
            *e = None;
        }
    }
    Score {
        per_victim,
        error_m: error,
        ghosts,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use sar_interfaces::messages::Ned;

    fn victim(id: u32, n: f64, e: f64) -> Victim {
        Victim {
            id,
            position: [n, e],
            heading_rad: 0.0,
            lying: true,
        }
    }

    fn roi(id: u32, n: f64, e: f64) -> Roi {
        Roi {
            id,
            position_ned: Ned::new(n, e, 0.0),
            ..Default::default()
        }
    }

    #[test]
    fn found_duplicated_missed_and_ghosts() {
        let victims = [victim(0, 0.0, 0.0), victim(1, 100.0, 0.0), victim(2, 0.0, 100.0)];
        let rois = [
            roi(1, 3.0, 4.0),   // victim 0, 5 m off
            roi(2, 101.0, 0.0), // victim 1
            roi(3, 99.0, 0.0),  // victim 1 again: a duplicate
            roi(4, 50.0, 50.0), // near nobody
            roi(5, 0.0, 108.5), // just outside the radius of victim 2
        ];
        let s = score(&victims, &rois, MATCH_RADIUS_M);
        assert_eq!(s.per_victim, vec![vec![1], vec![2, 3], vec![]]);
        assert_eq!(s.ghosts, vec![4, 5]);
        assert_eq!((s.found(), s.duplicated(), s.missed()), (1, 1, 1));
        assert_eq!(s.error_m, vec![Some(5.0), None, None]);
        assert_eq!(s.rms_error_m(), Some(5.0));
    }

    #[test]
    fn an_roi_between_two_victims_belongs_to_the_nearer() {
        let victims = [victim(0, 0.0, 0.0), victim(1, 10.0, 0.0)];
        let s = score(&victims, &[roi(7, 6.0, 0.0)], MATCH_RADIUS_M);
        assert_eq!(s.per_victim, vec![vec![], vec![7]]);
        assert_eq!(score(&victims, &[], MATCH_RADIUS_M).rms_error_m(), None);
    }
}
