//! The same search area drawn in the three tools' formats, and what each refuses.

use super::*;

/// A 400 m by 300 m field by PX4 SITL's home, with a 60 m square pond in it (exclusion),
/// vertices (lat, lon) anticlockwise, as a team would draw it.
const FIELD: [LatLon; 4] = [
    [47.3970, 8.5440],
    [47.3970, 8.5493],
    [47.3997, 8.5493],
    [47.3997, 8.5440],
];
const POND: [LatLon; 4] = [
    [47.3980, 8.5460],
    [47.3980, 8.5468],
    [47.3985, 8.5468],
    [47.3985, 8.5460],
];

fn json_pairs(ring: &[LatLon], lon_first: bool, close: bool) -> String {
    let mut v: Vec<String> = ring
        .iter()
        .map(|&[lat, lon]| {
            if lon_first {
                format!("[{lon}, {lat}]")
            } else {
                format!("[{lat}, {lon}]")
            }
        })
        .collect();
    if close {
        v.push(v[0].clone());
    }
    v.join(", ")
}

fn plan() -> String {
    format!(
        r#"{{
  "fileType": "Plan",
  "geoFence": {{
    "circles": [],
    "polygons": [
      {{ "inclusion": true, "polygon": [{}], "version": 1 }},
      {{ "inclusion": false, "polygon": [{}], "version": 1 }}
    ],
    "version": 2
  }},
  "groundStation": "QGroundControl",
  "mission": {{ "cruiseSpeed": 15, "firmwareType": 12, "hoverSpeed": 5, "items": [],
               "plannedHomePosition": [47.3977, 8.5456, 488], "vehicleType": 2, "version": 2 }},
  "rallyPoints": {{ "points": [], "version": 2 }},
  "version": 1
}}"#,
        json_pairs(&FIELD, false, false),
        json_pairs(&POND, false, false)
    )
}

fn geojson() -> String {
    format!(
        r#"{{ "type": "FeatureCollection", "features": [
  {{ "type": "Feature", "properties": {{ "name": "field" }},
     "geometry": {{ "type": "Polygon", "coordinates": [[{}], [{}]] }} }}
]}}"#,
        json_pairs(&FIELD, true, true),
        json_pairs(&POND, true, true)
    )
}

fn kml_ring(ring: &[LatLon]) -> String {
    let mut v: Vec<String> = ring.iter().map(|&[lat, lon]| format!("{lon},{lat},0")).collect();
    v.push(v[0].clone());
    v.join(" ")
}

fn kml() -> String {
    format!(
        r#"<?xml version="1.0" encoding="UTF-8"?>
<kml xmlns="http://www.opengis.net/kml/2.2">
  <Document>
    <name>Search</name>
    <Style id="area"><PolyStyle><color>7f00ff00</color></PolyStyle></Style>
    <Folder>
      <name>Areas</name>
      <Placemark>
        <name>Field</name>
        <styleUrl>#area</styleUrl>
        <Polygon>
          <outerBoundaryIs><LinearRing><coordinates>{}</coordinates></LinearRing></outerBoundaryIs>
          <innerBoundaryIs><LinearRing><coordinates>{}</coordinates></LinearRing></innerBoundaryIs>
        </Polygon>
      </Placemark>
    </Folder>
  </Document>
</kml>"#,
        kml_ring(&FIELD),
        kml_ring(&POND)
    )
}

fn rings(zones: &[Zone]) -> Vec<Vec<LatLon>> {
    zones.iter().map(|z| z.ring.clone()).collect()
}

#[test]
fn a_plan_a_geojson_with_a_hole_and_a_kml_give_the_same_area() {
    let want_in = vec![FIELD.to_vec()];
    let want_out = vec![POND.to_vec()];
    for (text, format) in [
        (plan(), Format::QgcPlan),
        (geojson(), Format::GeoJson),
        (kml(), Format::Kml),
    ] {
        assert_eq!(Format::detect(None, &text).unwrap(), format, "{text}");
        let a = parse(&text, format).unwrap_or_else(|e| panic!("{}: {e}", format.name()));
        assert_eq!(rings(&a.include), want_in, "{}", format.name());
        assert_eq!(rings(&a.exclude), want_out, "{}", format.name());
    }
    let k = parse(&kml(), Format::Kml).unwrap();
    assert_eq!(k.include[0].source, "Folder \"Areas\" / Placemark \"Field\"");
    assert_eq!(
        k.exclude[0].source,
        "Folder \"Areas\" / Placemark \"Field\" inner boundary 1"
    );
}

#[test]
fn in_the_local_frame_the_pond_is_out_and_the_field_around_it_in() {
    let a = parse(&geojson(), Format::GeoJson).unwrap();
    let home = GeoPoint {
        lat_deg: 47.3977,
        lon_deg: 8.5456,
        alt_m: 488.0,
    };
    let l = a.local(home);
    let frame = LocalFrame::new(home);
    let at = |lat_deg, lon_deg| {
        let n = frame.to_ned(&GeoPoint {
            lat_deg,
            lon_deg,
            alt_m: 488.0,
        });
        [n.north, n.east]
    };
    assert!(l.contains([0.0, 0.0]), "home is in the field");
    assert!(!l.contains(at(47.39825, 8.5464)), "the pond's middle");
    assert!(l.contains(at(47.39825, 8.5472)), "east of the pond");
    assert!(!l.contains(at(47.3960, 8.5456)), "south of the field");
    // 400 m by 300 m, less the pond: the field's area in square metres, to 1 %.
    let field = l.include[0].area().abs();
    let pond = l.exclude[0].area().abs();
    assert!((field - 300.3 * 399.1).abs() < 0.01 * field, "{field}");
    assert!((pond - 55.6 * 60.2).abs() < 0.01 * pond, "{pond}");
}

#[test]
fn a_fence_circle_is_never_kinder_than_the_circle() {
    let text = r#"{"fileType": "Plan", "geoFence": {"version": 2, "polygons": [], "circles": [
        {"inclusion": true, "version": 1, "circle": {"center": [47.3977, 8.5456], "radius": 200}},
        {"inclusion": false, "version": 1, "circle": {"center": [47.3980, 8.5460], "radius": 30}}]}}"#;
    let a = parse(text, Format::QgcPlan).unwrap();
    assert_eq!(a.include[0].ring.len(), CIRCLE_SIDES);
    let c = |z: &Zone, lat_deg, lon_deg| {
        let f = LocalFrame::new(GeoPoint {
            lat_deg,
            lon_deg,
            alt_m: 0.0,
        });
        z.ring
            .iter()
            .map(|&[lat_deg, lon_deg]| {
                f.to_ned(&GeoPoint {
                    lat_deg,
                    lon_deg,
                    alt_m: 0.0,
                })
            })
            .map(|n| n.north.hypot(n.east))
            .collect::<Vec<f64>>()
    };
    // The inclusion's vertices on the circle (its edges inside it); the exclusion's
    // outside, far enough that its edges' midpoints are on the circle.
    for r in c(&a.include[0], 47.3977, 8.5456) {
        assert!((r - 200.0).abs() < 0.01, "{r}");
    }
    let mid = 30.0 / (std::f64::consts::PI / CIRCLE_SIDES as f64).cos();
    for r in c(&a.exclude[0], 47.3980, 8.5460) {
        assert!((r - mid).abs() < 0.01 && r > 30.0, "{r}");
    }
}

#[test]
fn a_version_one_plan_fence_is_one_inclusion() {
    let text = format!(
        r#"{{"fileType": "Plan", "geoFence": {{"version": 1, "polygon": [{}]}}}}"#,
        json_pairs(&FIELD, false, false)
    );
    let a = parse(&text, Format::QgcPlan).unwrap();
    assert_eq!(rings(&a.include), vec![FIELD.to_vec()]);
    assert!(a.exclude.is_empty());
}

#[test]
fn a_multipolygon_gives_one_inclusion_each() {
    let east: Vec<LatLon> = FIELD.iter().map(|&[lat, lon]| [lat, lon + 0.01]).collect();
    let text = format!(
        r#"{{"type": "MultiPolygon", "coordinates": [[[{}]], [[{}]]]}}"#,
        json_pairs(&FIELD, true, true),
        json_pairs(&east, true, true)
    );
    let a = parse(&text, Format::GeoJson).unwrap();
    assert_eq!(rings(&a.include), vec![FIELD.to_vec(), east]);
    assert_eq!(a.include[1].source, "geometry polygon 1");
}

fn refused(text: &str, format: Format) -> String {
    match parse(text, format) {
        Ok(a) => panic!("accepted: {a:?}"),
        Err(e) => e.to_string(),
    }
}

#[test]
fn a_bad_area_is_refused_naming_where() {
    // A latitude past the pole, in the second polygon's third vertex.
    let bad = plan().replacen("47.398", "97.398", 1);
    let e = refused(&bad, Format::QgcPlan);
    assert!(
        e.contains("geoFence.polygons[1], vertex 0: latitude 97.398"),
        "{e}"
    );
    // Infinity is no latitude either: JSON has no way to write it (serde_json refuses
    // 1e999 at its place), KML's numbers are Rust's (`inf`, `NaN` parse).
    let e = refused(&plan().replacen("47.397", "1e999", 1), Format::QgcPlan);
    assert!(
        e.starts_with("geoFence.polygons[0].polygon[0][0]: number out of range"),
        "{e}"
    );
    let e = refused(&kml().replacen(",47.397,", ",inf,", 1), Format::Kml);
    assert!(
        e.contains("Placemark \"Field\", vertex 0: latitude inf is outside -90..90"),
        "{e}"
    );
    let e = refused(&kml().replacen("8.544,", "NaN,", 1), Format::Kml);
    assert!(e.contains("vertex 0: longitude NaN"), "{e}");
    // A bow tie: two edges crossing.
    let bow = format!(
        r#"{{"type": "Polygon", "coordinates": [[{}]]}}"#,
        json_pairs(&[FIELD[0], FIELD[2], FIELD[1], [47.3990, 8.5450]], true, true)
    );
    let e = refused(&bow, Format::GeoJson);
    assert!(e.contains("geometry: edges 0 and 2 cross"), "{e}");
    // Two vertices and the closing one.
    let thin = format!(
        r#"{{"type": "Polygon", "coordinates": [[{}]]}}"#,
        json_pairs(&FIELD[..2], true, true)
    );
    let e = refused(&thin, Format::GeoJson);
    assert!(e.contains("at least 3 vertices, this one has 2"), "{e}");
    // A point is no area.
    let e = refused(
        r#"{"type": "Point", "coordinates": [8.5, 47.4]}"#,
        Format::GeoJson,
    );
    assert!(e.contains("geometry: a Point, not a Polygon"), "{e}");
    // A plan with no fence, and one whose fence only forbids.
    let e = refused(r#"{"fileType": "Plan", "mission": {}}"#, Format::QgcPlan);
    assert!(e.contains("geoFence: the plan has no geofence"), "{e}");
    let only_out = plan().replace(r#""inclusion": true"#, r#""inclusion": false"#);
    assert!(refused(&only_out, Format::QgcPlan).contains("only exclusion zones"));
    // A wrong type where QGroundControl writes a bool: the path to it.
    let e = refused(
        &plan().replacen(r#""inclusion": true"#, r#""inclusion": "yes""#, 1),
        Format::QgcPlan,
    );
    assert!(
        e.starts_with("geoFence.polygons[0].inclusion: invalid type"),
        "{e}"
    );
    // KML: a line where an area was expected, and a broken document.
    let line = kml()
        .replace(
            "<Polygon>",
            "<LineString><coordinates>8.5,47.4 8.6,47.4</coordinates></LineString><!--",
        )
        .replace("</Polygon>", "-->");
    let e = refused(&line, Format::Kml);
    assert!(e.contains("Placemark \"Field\": a point, line or model"), "{e}");
    let e = refused(&kml()[..300], Format::Kml);
    assert!(e.starts_with("not KML"), "{e}");
    assert!(
        refused(
            "<kml xmlns=\"http://www.opengis.net/kml/2.2\"><Document/></kml>",
            Format::Kml
        )
        .contains("no polygon in it")
    );
}

#[test]
fn the_format_comes_from_the_name_first_then_the_text() {
    fn p(s: &str) -> Option<&Path> {
        Some(Path::new(s))
    }
    assert_eq!(Format::detect(p("a.PLAN"), "").unwrap(), Format::QgcPlan);
    assert_eq!(Format::detect(p("a.geojson"), "").unwrap(), Format::GeoJson);
    assert_eq!(Format::detect(p("a.kml"), "").unwrap(), Format::Kml);
    assert!(Format::detect(p("a.kmz"), "").unwrap_err().0.contains("unzip"));
    assert_eq!(Format::detect(p("a.json"), &geojson()).unwrap(), Format::GeoJson);
    assert_eq!(Format::detect(p("a.txt"), &plan()).unwrap(), Format::QgcPlan);
    assert!(Format::detect(None, "lat,lon\n47,8\n").is_err());
}

#[test]
fn read_names_the_file_and_its_format() {
    let dir = std::env::temp_dir().join(format!("sar-area-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let f = dir.join("field.kml");
    std::fs::write(&f, kml()).unwrap();
    assert_eq!(rings(&read(&f).unwrap().include), vec![FIELD.to_vec()]);
    std::fs::write(&f, kml().replace("8.5493", "200.5")).unwrap();
    let e = read(&f).unwrap_err().to_string();
    assert!(e.starts_with(&format!("{} (KML): ", f.display())), "{e}");
    assert!(e.contains("longitude 200.5 is outside -180..180"), "{e}");
    let e = read(&dir.join("none.plan")).unwrap_err().to_string();
    assert!(e.contains("none.plan"), "{e}");
    std::fs::remove_dir_all(&dir).unwrap();
}
