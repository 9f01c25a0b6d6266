//! Search areas as teams draw them: the geofence of a QGroundControl `.plan` (inclusion and
//! exclusion polygons and circles), a GeoJSON Polygon or MultiPolygon (its holes are no-fly
//! zones), or a KML polygon, read into one [`SearchArea`]: inclusion zones to sweep and
//! exclusion zones to keep out of, each a ring of (latitude, longitude) in degrees.
//!
//! Invariant: a [`SearchArea`] this crate returns has at least one inclusion zone, and every
//! zone is a simple ring (no two edges crossing) of at least three distinct, finite,
//! in-range vertices enclosing some area, not repeated at the end. Anything else is refused
//! with an error naming where in the file it went wrong (`geoFence.polygons[1].polygon[3]`,
//! `features[0] hole 1`, `Placemark "Lake"`), and nothing in the file is ignored silently:
//! a line or a point where a polygon was expected is an error too.

use sar_interfaces::geo::{LocalFrame, Point2, Polygon};
use sar_interfaces::messages::{GeoPoint, Ned};
use std::fmt;
use std::path::Path;

/// (latitude, longitude), degrees: the order of a scenario's `geofence.latlon` and of
/// QGroundControl's files (GeoJSON and KML write longitude first; the readers swap).
pub type LatLon = [f64; 2];

/// One zone of a search area.
#[derive(Debug, Clone, PartialEq)]
pub struct Zone {
    /// Where in the file it came from, for messages about it.
    pub source: String,
    pub ring: Vec<LatLon>,
}

/// What the vehicle may sweep: inside an inclusion zone and outside every exclusion zone.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct SearchArea {
    pub include: Vec<Zone>,
    pub exclude: Vec<Zone>,
}

/// A search area in the local frame about home (metres north and east).
#[derive(Debug, Clone, PartialEq)]
pub struct LocalArea {
    pub include: Vec<Polygon>,
    pub exclude: Vec<Polygon>,
}

impl LocalArea {
    /// Inside an inclusion zone and outside every exclusion zone.
    pub fn contains(&self, p: Point2) -> bool {
        self.include.iter().any(|z| z.contains(p)) && !self.exclude.iter().any(|z| z.contains(p))
    }
}

impl SearchArea {
    /// The zones in PX4's local frame about `home` (the fence is absolute; home is where
    /// PX4 says it is at arming).
    pub fn local(&self, home: GeoPoint) -> LocalArea {
        let frame = LocalFrame::new(home);
        let project = |z: &Zone| local_polygon(&frame, &z.ring);
        LocalArea {
            include: self.include.iter().map(project).collect(),
            exclude: self.exclude.iter().map(project).collect(),
        }
    }
}

/// The formats [`parse`] reads.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Format {
    /// A QGroundControl plan (`.plan`): its `geoFence`.
    QgcPlan,
    /// GeoJSON (RFC 7946): Polygon and MultiPolygon geometries, bare or in Features.
    GeoJson,
    /// KML: Polygons, bare or in Placemarks, MultiGeometries, Folders and Documents.
    Kml,
}

impl Format {
    pub fn name(self) -> &'static str {
        match self {
            Format::QgcPlan => "QGroundControl plan",
            Format::GeoJson => "GeoJSON",
            Format::Kml => "KML",
        }
    }

    /// From the file name's extension, else from the text: XML is KML, JSON with
    /// `"fileType": "Plan"` a plan, other JSON GeoJSON.
    pub fn detect(path: Option<&Path>, text: &str) -> Result<Format, AreaError> {
        let ext = path
            .and_then(|p| p.extension())
            .and_then(|e| e.to_str())
            .map(str::to_ascii_lowercase);
        match ext.as_deref() {
            Some("plan") => return Ok(Format::QgcPlan),
            Some("geojson") => return Ok(Format::GeoJson),
            Some("kml") => return Ok(Format::Kml),
            Some("kmz") => {
                return Err(AreaError::new(
                    "a KMZ file is a zipped KML: unzip it and give the doc.kml inside",
                ));
            }
            _ => {}
        }
        let head = text.trim_start_matches('\u{feff}').trim_start();
        if head.starts_with('<') {
            return Ok(Format::Kml);
        }
        if head.starts_with('{') {
            let v: serde_json::Value =
                serde_json::from_str(text).map_err(|e| AreaError(format!("not valid JSON: {e}")))?;
            return Ok(if v.get("fileType").and_then(|t| t.as_str()) == Some("Plan") {
                Format::QgcPlan
            } else {
                Format::GeoJson
            });
        }
        Err(AreaError::new(
            "not a QGroundControl plan, GeoJSON or KML file (neither JSON nor XML)",
        ))
    }
}

/// Why an area was refused, naming where.
#[derive(Debug, Clone, PartialEq)]
pub struct AreaError(pub String);

impl AreaError {
    fn new(m: impl Into<String>) -> Self {
        Self(m.into())
    }
}

impl fmt::Display for AreaError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.0)
    }
}

impl std::error::Error for AreaError {}

/// Reads `path` in the format its extension or content says.
pub fn read(path: &Path) -> Result<SearchArea, AreaError> {
    let text = std::fs::read_to_string(path).map_err(|e| AreaError(format!("{}: {e}", path.display())))?;
    let format =
        Format::detect(Some(path), &text).map_err(|e| AreaError(format!("{}: {e}", path.display())))?;
    parse(&text, format).map_err(|e| AreaError(format!("{} ({}): {e}", path.display(), format.name())))
}

/// Reads `text` as `format` and checks every zone.
pub fn parse(text: &str, format: Format) -> Result<SearchArea, AreaError> {
    let mut area = match format {
        Format::QgcPlan => qgc::parse(text)?,
        Format::GeoJson => geojson_area::parse(text)?,
        Format::Kml => kml_area::parse(text)?,
    };
    if area.include.is_empty() {
        return Err(AreaError::new(if area.exclude.is_empty() {
            "no polygon in it: nothing to search"
        } else {
            "only exclusion zones in it: nothing to search"
        }));
    }
    for z in area.include.iter_mut().chain(area.exclude.iter_mut()) {
        check_zone(z)?;
    }
    Ok(area)
}

/// Drops a closing vertex equal to the first and repeated vertices, then checks ranges and
/// that the ring is simple and encloses area (measured in metres about its first vertex).
fn check_zone(z: &mut Zone) -> Result<(), AreaError> {
    for (i, &[lat, lon]) in z.ring.iter().enumerate() {
        if !lat.is_finite() || !(-90.0..=90.0).contains(&lat) {
            return Err(AreaError(format!(
                "{}, vertex {i}: latitude {lat} is outside -90..90",
                z.source
            )));
        }
        if !lon.is_finite() || !(-180.0..=180.0).contains(&lon) {
            return Err(AreaError(format!(
                "{}, vertex {i}: longitude {lon} is outside -180..180",
                z.source
            )));
        }
    }
    z.ring.dedup();
    if z.ring.len() > 1 && z.ring.first() == z.ring.last() {
        z.ring.pop();
    }
    let Some(&[lat_deg, lon_deg]) = z.ring.first() else {
        return Err(AreaError(format!("{}: no vertices", z.source)));
    };
    let frame = LocalFrame::new(GeoPoint {
        lat_deg,
        lon_deg,
        alt_m: 0.0,
    });
    let local = local_polygon(&frame, &z.ring);
    local
        .validate()
        .map_err(|e| AreaError(format!("{}: {e}", z.source)))
}

/// `ring` in `frame`, at the frame's origin's altitude (a fence is horizontal).
fn local_polygon(frame: &LocalFrame, ring: &[LatLon]) -> Polygon {
    Polygon::new(
        ring.iter()
            .map(|&[lat_deg, lon_deg]| {
                let n = frame.to_ned(&GeoPoint {
                    lat_deg,
                    lon_deg,
                    alt_m: frame.home.alt_m,
                });
                [n.north, n.east]
            })
            .collect(),
    )
}

/// A circle of `radius_m` about `center` as a polygon of [`CIRCLE_SIDES`] sides: inscribed
/// for an inclusion (every point of it is inside the circle), circumscribed for an
/// exclusion (it covers the whole circle), so that the polygon is never kinder than the
/// circle the operator drew.
fn circle(center: LatLon, radius_m: f64, inclusion: bool) -> Vec<LatLon> {
    let frame = LocalFrame::new(GeoPoint {
        lat_deg: center[0],
        lon_deg: center[1],
        alt_m: 0.0,
    });
    let step = std::f64::consts::TAU / CIRCLE_SIDES as f64;
    let r = if inclusion {
        radius_m
    } else {
        radius_m / (step / 2.0).cos()
    };
    (0..CIRCLE_SIDES)
        .map(|i| {
            let a = i as f64 * step;
            let g = frame.to_geo(&Ned::new(r * a.cos(), r * a.sin(), 0.0));
            [g.lat_deg, g.lon_deg]
        })
        .collect()
}

/// Sides of the polygon a fence circle becomes: 1.3 % of the radius between the inscribed
/// polygon's edge and the circle.
pub const CIRCLE_SIDES: usize = 20;

mod qgc {
    //! QGroundControl's plan file: `geoFence` version 2 (`polygons[]` and `circles[]`, each
    //! with `inclusion`), and version 1's single `polygon` (an inclusion). Coordinates are
    //! [lat, lon] or [lat, lon, alt].
    use super::{AreaError, LatLon, SearchArea, Zone, circle};
    use serde::Deserialize;

    #[derive(Deserialize)]
    #[serde(rename_all = "camelCase")]
    struct Plan {
        file_type: String,
        geo_fence: Option<GeoFence>,
    }

    #[derive(Deserialize)]
    struct GeoFence {
        #[serde(default)]
        polygons: Vec<FencePolygon>,
        #[serde(default)]
        circles: Vec<FenceCircle>,
        /// Version 1: one inclusion polygon.
        #[serde(default)]
        polygon: Vec<Vec<f64>>,
    }

    #[derive(Deserialize)]
    struct FencePolygon {
        inclusion: bool,
        polygon: Vec<Vec<f64>>,
    }

    #[derive(Deserialize)]
    struct FenceCircle {
        inclusion: bool,
        circle: Circle,
    }

    #[derive(Deserialize)]
    struct Circle {
        center: Vec<f64>,
        radius: f64,
    }

    fn point(v: &[f64], at: &str) -> Result<LatLon, AreaError> {
        match v {
            [lat, lon] | [lat, lon, _] => Ok([*lat, *lon]),
            _ => Err(AreaError(format!(
                "{at}: a coordinate is [latitude, longitude], this has {} numbers",
                v.len()
            ))),
        }
    }

    fn ring(points: &[Vec<f64>], at: &str) -> Result<Vec<LatLon>, AreaError> {
        points
            .iter()
            .enumerate()
            .map(|(i, p)| point(p, &format!("{at}[{i}]")))
            .collect()
    }

    pub(super) fn parse(text: &str) -> Result<SearchArea, AreaError> {
        let de = &mut serde_json::Deserializer::from_str(text);
        let plan: Plan = serde_path_to_error::deserialize(de)
            .map_err(|e| AreaError(format!("{}: {}", e.path(), e.inner())))?;
        if plan.file_type != "Plan" {
            return Err(AreaError(format!(
                "fileType: \"{}\", not \"Plan\"",
                plan.file_type
            )));
        }
        let fence = plan.geo_fence.ok_or_else(|| {
            AreaError::new("geoFence: the plan has no geofence (draw the search area as a fence polygon)")
        })?;
        let mut area = SearchArea::default();
        if !fence.polygon.is_empty() {
            area.include.push(Zone {
                source: "geoFence.polygon".into(),
                ring: ring(&fence.polygon, "geoFence.polygon")?,
            });
        }
        for (i, p) in fence.polygons.iter().enumerate() {
            let source = format!("geoFence.polygons[{i}]");
            let zone = Zone {
                ring: ring(&p.polygon, &format!("{source}.polygon"))?,
                source,
            };
            if p.inclusion {
                area.include.push(zone)
            } else {
                area.exclude.push(zone)
            }
        }
        for (i, c) in fence.circles.iter().enumerate() {
            let source = format!("geoFence.circles[{i}]");
            let center = point(&c.circle.center, &format!("{source}.circle.center"))?;
            if !(c.circle.radius.is_finite() && c.circle.radius > 0.0) {
                return Err(AreaError(format!(
                    "{source}.circle.radius: {} is not a length",
                    c.circle.radius
                )));
            }
            let zone = Zone {
                ring: circle(center, c.circle.radius, c.inclusion),
                source,
            };
            if c.inclusion {
                area.include.push(zone)
            } else {
                area.exclude.push(zone)
            }
        }
        Ok(area)
    }
}

mod geojson_area {
    //! GeoJSON: every Polygon and MultiPolygon, in a bare geometry, a Feature, a
    //! FeatureCollection or a GeometryCollection; the first ring of each polygon is an
    //! inclusion, the others (its holes) exclusions. Positions are [lon, lat(, alt)].
    use super::{AreaError, LatLon, SearchArea, Zone};
    use geojson::{GeoJson, Geometry, GeometryValue, PolygonType};

    pub(super) fn parse(text: &str) -> Result<SearchArea, AreaError> {
        let g: GeoJson = text.parse().map_err(|e| AreaError(format!("not GeoJSON: {e}")))?;
        let mut area = SearchArea::default();
        match g {
            GeoJson::Geometry(g) => geometry(&g, "geometry", &mut area)?,
            GeoJson::Feature(f) => feature(f.geometry.as_ref(), "feature", &mut area)?,
            GeoJson::FeatureCollection(c) => {
                for (i, f) in c.features.iter().enumerate() {
                    feature(f.geometry.as_ref(), &format!("features[{i}]"), &mut area)?;
                }
            }
        }
        Ok(area)
    }

    fn feature(g: Option<&Geometry>, at: &str, area: &mut SearchArea) -> Result<(), AreaError> {
        let g = g.ok_or_else(|| AreaError(format!("{at}: a feature with no geometry")))?;
        geometry(g, at, area)
    }

    fn geometry(g: &Geometry, at: &str, area: &mut SearchArea) -> Result<(), AreaError> {
        match &g.value {
            GeometryValue::Polygon { coordinates } => polygon(coordinates, at, area),
            GeometryValue::MultiPolygon { coordinates } => {
                for (i, p) in coordinates.iter().enumerate() {
                    polygon(p, &format!("{at} polygon {i}"), area)?;
                }
                Ok(())
            }
            GeometryValue::GeometryCollection { geometries } => {
                for (i, g) in geometries.iter().enumerate() {
                    geometry(g, &format!("{at}.geometries[{i}]"), area)?;
                }
                Ok(())
            }
            other => Err(AreaError(format!(
                "{at}: a {}, not a Polygon or MultiPolygon (a search area encloses ground)",
                other.type_name()
            ))),
        }
    }

    fn polygon(rings: &PolygonType, at: &str, area: &mut SearchArea) -> Result<(), AreaError> {
        for (i, r) in rings.iter().enumerate() {
            let source = if i == 0 {
                at.to_string()
            } else {
                format!("{at} hole {i}")
            };
            let ring = r
                .iter()
                .enumerate()
                .map(|(j, p)| match p.as_slice() {
                    [lon, lat] | [lon, lat, _] => Ok([*lat, *lon]),
                    s => Err(AreaError(format!(
                        "{source}, position {j}: a position is [longitude, latitude], this has {} numbers",
                        s.len()
                    ))),
                })
                .collect::<Result<Vec<LatLon>, _>>()?;
            let zone = Zone { source, ring };
            if i == 0 {
                area.include.push(zone)
            } else {
                area.exclude.push(zone)
            }
        }
        if rings.is_empty() {
            return Err(AreaError(format!("{at}: a polygon with no rings")));
        }
        Ok(())
    }
}

mod kml_area {
    //! KML: every Polygon in the document (bare, in Placemarks, MultiGeometries, Folders,
    //! Documents); the outer boundary is an inclusion, each inner boundary an exclusion.
    //! Coordinates are "lon,lat[,alt]" tuples.
    use super::{AreaError, SearchArea, Zone};
    use kml::types::{Geometry, LinearRing, Polygon};
    use kml::{Kml, KmlReader};

    pub(super) fn parse(text: &str) -> Result<SearchArea, AreaError> {
        let doc: Kml<f64> = KmlReader::<_, f64>::from_string(text)
            .read()
            .map_err(|e| AreaError(format!("not KML: {e}")))?;
        let mut area = SearchArea::default();
        let mut placemarks = 0;
        element(&doc, "document", &mut area, &mut placemarks)?;
        Ok(area)
    }

    fn element(k: &Kml<f64>, at: &str, area: &mut SearchArea, n: &mut usize) -> Result<(), AreaError> {
        match k {
            Kml::KmlDocument(d) => children(&d.elements, at, area, n),
            Kml::Document { elements, .. } => children(elements, at, area, n),
            Kml::Folder(f) => children(&f.elements, &named(at, "Folder", f.name.as_deref()), area, n),
            Kml::Placemark(p) => {
                *n += 1;
                let at = named(at, "Placemark", p.name.as_deref().or(Some(&format!("#{n}"))));
                match &p.geometry {
                    Some(g) => geometry(g, &at, area),
                    // A placemark with no geometry (a label) encloses nothing and forbids nothing.
                    None => Ok(()),
                }
            }
            Kml::Polygon(p) => polygon(p, &format!("{at} Polygon"), area),
            Kml::MultiGeometry(m) => {
                for (i, g) in m.geometries.iter().enumerate() {
                    geometry(g, &format!("{at} MultiGeometry[{i}]"), area)?;
                }
                Ok(())
            }
            Kml::Point(_) | Kml::LineString(_) | Kml::LinearRing(_) => Err(AreaError(format!(
                "{at}: a point or a line outside any polygon (a search area encloses ground)"
            ))),
            // Styles, links, schema data and the like say nothing about the area.
            _ => Ok(()),
        }
    }

    fn children(
        elements: &[Kml<f64>],
        at: &str,
        area: &mut SearchArea,
        n: &mut usize,
    ) -> Result<(), AreaError> {
        elements.iter().try_for_each(|e| element(e, at, area, n))
    }

    fn named(at: &str, what: &str, name: Option<&str>) -> String {
        let this = match name {
            Some(n) => format!("{what} \"{n}\""),
            None => what.to_string(),
        };
        if at == "document" {
            this
        } else {
            format!("{at} / {this}")
        }
    }

    fn geometry(g: &Geometry<f64>, at: &str, area: &mut SearchArea) -> Result<(), AreaError> {
        match g {
            Geometry::Polygon(p) => polygon(p, at, area),
            Geometry::MultiGeometry(m) => {
                for (i, g) in m.geometries.iter().enumerate() {
                    geometry(g, &format!("{at} MultiGeometry[{i}]"), area)?;
                }
                Ok(())
            }
            _ => Err(AreaError(format!(
                "{at}: a point, line or model, not a Polygon (a search area encloses ground)"
            ))),
        }
    }

    fn ring(r: &LinearRing<f64>) -> Vec<[f64; 2]> {
        r.coords.iter().map(|c| [c.y, c.x]).collect()
    }

    fn polygon(p: &Polygon<f64>, at: &str, area: &mut SearchArea) -> Result<(), AreaError> {
        area.include.push(Zone {
            source: at.to_string(),
            ring: ring(&p.outer),
        });
        for (i, inner) in p.inner.iter().enumerate() {
            area.exclude.push(Zone {
                source: format!("{at} inner boundary {}", i + 1),
                ring: ring(inner),
            });
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests;
