//! A self-contained HTML page that plays a BVH motion in 3-D.
//!
//! The page needs no network and no library: the BVH text (and optionally
//! each frame's skeleton curve from the sidecar) is embedded as JSON, and
//! a small script parses it, runs forward kinematics (channels in file
//! order, intrinsic) and draws on a 2-D canvas with a perspective orbit
//! camera. Drag to orbit, wheel to zoom, space to play or pause, the
//! arrow keys to step; hovering a joint shows its name. `#frame=N` in the
//! address opens the page paused at frame N.
//!
//! When the page has run, `<body>` carries `data-frames` (the BVH's frame
//! count) and `data-ready="yes"`; script errors are listed on the page.

use serde_json::json;

const TEMPLATE: &str = include_str!("viewer.html");

/// One frame's skeleton curve for the overlay, in the BVH's units and axes.
#[derive(Debug, Clone, PartialEq)]
pub struct CurveOverlay {
    /// Curve points.
    pub points: Vec<[f64; 3]>,
    /// Parent point of each (`None` at the root).
    pub parents: Vec<Option<usize>>,
}

/// The viewer page of `bvh_text`, titled `title`, with an optional
/// skeleton-curve overlay per frame.
pub fn html(bvh_text: &str, title: &str, curves: Option<&[Option<CurveOverlay>]>) -> String {
    html_with_voxels(bvh_text, title, curves, None)
}

/// [`html`] with, optionally, each frame's voxels (points in the BVH's
/// units and axes) drawn behind the skeleton.
pub fn html_with_voxels(
    bvh_text: &str,
    title: &str,
    curves: Option<&[Option<CurveOverlay>]>,
    voxels: Option<&[Vec<[f64; 3]>]>,
) -> String {
    let curves = curves.map(|c| {
        c.iter()
            .map(|f| {
                f.as_ref()
                    .map(|f| json!({"points": f.points, "parents": f.parents}))
            })
            .collect::<Vec<_>>()
    });
    // Voxels as flat coordinate lists, rounded to 1e-4 of the unit.
    let voxels = voxels.map(|v| {
        v.iter()
            .map(|f| {
                f.iter()
                    .flat_map(|p| p.map(|x| (x * 1e4).round() / 1e4))
                    .collect::<Vec<f64>>()
            })
            .collect::<Vec<_>>()
    });
    let data = json!({"bvh": bvh_text, "title": title, "curves": curves, "voxels": voxels});
    // Inside <script>, "</" must not appear: JSON allows "<" as \u003c.
    let text = data.to_string().replace('<', "\\u003c");
    TEMPLATE.replace("__VOXKIN_DATA__", &text)
}

/// The skeleton curves of a solve sidecar (`motion.json`), converted to
/// the BVH's units and Y-up axes, one entry per frame (`None` where a
/// frame has none).
pub fn curves_from_sidecar(
    sidecar: &serde_json::Value,
) -> Result<Vec<Option<CurveOverlay>>, String> {
    let frames = sidecar["frames"]
        .as_array()
        .ok_or("the sidecar has no \"frames\" list")?;
    let mm_per_unit = match sidecar["bvh_units"].as_str() {
        Some("mm") | None => 1.0,
        Some("cm") => 10.0,
        Some("m") => 1000.0,
        Some(u) => return Err(format!("unknown bvh_units '{u}' in the sidecar")),
    };
    let z_up = sidecar["input_up"].as_str() == Some("z");
    let point = |v: &serde_json::Value| -> Option<[f64; 3]> {
        let a = v.as_array()?;
        let p = [
            a.first()?.as_f64()?,
            a.get(1)?.as_f64()?,
            a.get(2)?.as_f64()?,
        ];
        let p = if z_up { [p[0], p[2], -p[1]] } else { p };
        Some(p.map(|x| x / mm_per_unit))
    };
    Ok(frames
        .iter()
        .map(|f| {
            let c = &f["skeleton_curve"];
            let points: Vec<[f64; 3]> = c["points"]
                .as_array()?
                .iter()
                .map(point)
                .collect::<Option<_>>()?;
            let parents: Vec<Option<usize>> = c["parents"]
                .as_array()?
                .iter()
                .map(|p| p.as_u64().map(|x| x as usize).filter(|&x| x < points.len()))
                .collect();
            (parents.len() == points.len()).then_some(CurveOverlay { points, parents })
        })
        .collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_page_embeds_the_motion_without_closing_its_script() {
        let page = html("HIERARCHY </script> <b>", "a</script>", None);
        assert_eq!(
            page.matches("</script>").count(),
            TEMPLATE.matches("</script>").count()
        );
        assert!(page.contains("\\u003c/script>"));
        assert!(!page.contains("__VOXKIN_DATA__"));
    }

    #[test]
    fn voxels_are_embedded_per_frame() {
        let page = html_with_voxels(
            "HIERARCHY",
            "t",
            None,
            Some(&[vec![[1.0, 2.0, 3.00004]], vec![]]),
        );
        assert!(
            page.contains("\"voxels\":[[1.0,2.0,3.0],[]]"),
            "{}",
            &page[page.len() - 300..]
        );
        assert!(html("HIERARCHY", "t", None).contains("\"voxels\":null"));
    }

    #[test]
    fn sidecar_curves_come_in_bvh_units_and_y_up() {
        let sidecar = json!({
            "bvh_units": "cm", "input_up": "z",
            "frames": [
                {"skeleton_curve": {"points": [[10.0, 20.0, 30.0], [0.0, 0.0, 100.0]], "parents": [null, 0]}},
                {"error": "empty volume"},
            ]
        });
        let c = curves_from_sidecar(&sidecar).unwrap();
        assert_eq!(c.len(), 2);
        let f0 = c[0].as_ref().unwrap();
        assert_eq!(f0.points[0], [1.0, 3.0, -2.0]);
        assert_eq!(f0.points[1], [0.0, 10.0, 0.0]);
        assert_eq!(f0.parents, vec![None, Some(0)]);
        assert!(c[1].is_none());
        assert!(curves_from_sidecar(&json!({"frames": 3})).is_err());
    }
}
