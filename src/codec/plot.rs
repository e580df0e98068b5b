//! The codec's figures as small self-contained SVGs (no plotting dependency): the methods' MAE
//! (Fig. codec-analysis (a)) and the latent-width sweep, codec and Frame PCA (b).

use super::pipeline::SweepPoint;
use std::fmt::Write;

/// An SVG document `w` x `h` on white, titled.
fn svg_open(w: f64, h: f64, title: &str) -> String {
    let mut s = String::new();
    let _ = writeln!(
        s,
        r#"<svg xmlns="http://www.w3.org/2000/svg" width="{w}" height="{h}" font-family="sans-serif" font-size="12">"#
    );
    let _ = writeln!(s, r#"<rect width="100%" height="100%" fill="white"/>"#);
    let _ = writeln!(s, r#"<text x="{}" y="18" text-anchor="middle">{title}</text>"#, w / 2.0);
    s
}

/// Render the sweep as an SVG document.
pub(crate) fn sweep_svg(points: &[SweepPoint]) -> String {
    let (w, h) = (480.0f64, 320.0f64);
    let (left, right, top, bottom) = (60.0, 20.0, 30.0, 50.0);
    let xs: Vec<f64> = points.iter().map(|p| p.width as f64).collect();
    let ys = points.iter().flat_map(|p| [p.codec_deg, p.pca_deg]).filter(|v| v.is_finite());
    let y_max = ys.fold(0.0f64, f64::max).max(1e-6) * 1.1;
    let x_min = xs.iter().copied().fold(f64::INFINITY, f64::min);
    let x_max = xs.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    let x_span = if x_max > x_min { x_max - x_min } else { 1.0 };
    let px = |x: f64| left + (x - x_min) / x_span * (w - left - right);
    let py = |y: f64| top + (1.0 - y / y_max) * (h - top - bottom);
    let mut s = svg_open(w, h, "Hand codec: validation MAE vs latent width");
    let _ = writeln!(
        s,
        r#"<line x1="{left}" y1="{}" x2="{}" y2="{}" stroke="black"/><line x1="{left}" y1="{top}" x2="{left}" y2="{}" stroke="black"/>"#,
        h - bottom,
        w - right,
        h - bottom,
        h - bottom
    );
    for k in 0..=4 {
        let y = y_max * k as f64 / 4.0;
        let _ = writeln!(s, r#"<text x="{}" y="{}" text-anchor="end">{y:.2}</text>"#, left - 6.0, py(y) + 4.0);
    }
    for p in points {
        let _ = writeln!(
            s,
            r#"<text x="{}" y="{}" text-anchor="middle">{}</text>"#,
            px(p.width as f64),
            h - bottom + 18.0,
            p.width
        );
    }
    let _ =
        writeln!(s, r#"<text x="{}" y="{}" text-anchor="middle">latent dimensions per hand</text>"#, w / 2.0, h - 10.0);
    let _ = writeln!(
        s,
        r#"<text x="14" y="{}" transform="rotate(-90 14 {})" text-anchor="middle">MAE per joint (deg)</text>"#,
        h / 2.0,
        h / 2.0
    );
    for (name, color, get) in [
        ("chunk Transformer codec", "#1f77b4", (|p: &SweepPoint| p.codec_deg) as fn(&SweepPoint) -> f64),
        ("Frame PCA", "#d62728", |p: &SweepPoint| p.pca_deg),
    ] {
        let pts: Vec<String> = points.iter().map(|p| format!("{:.1},{:.1}", px(p.width as f64), py(get(p)))).collect();
        let _ = writeln!(s, r#"<polyline fill="none" stroke="{color}" stroke-width="2" points="{}"/>"#, pts.join(" "));
        for p in points {
            let _ = writeln!(
                s,
                r#"<circle cx="{:.1}" cy="{:.1}" r="3.5" fill="{color}"/>"#,
                px(p.width as f64),
                py(get(p))
            );
        }
        let ly = if color == "#1f77b4" { top + 10.0 } else { top + 26.0 };
        let _ = writeln!(
            s,
            r#"<line x1="{}" y1="{ly}" x2="{}" y2="{ly}" stroke="{color}" stroke-width="2"/><text x="{}" y="{}">{name}</text>"#,
            w - 200.0,
            w - 180.0,
            w - 175.0,
            ly + 4.0
        );
    }
    s.push_str("</svg>\n");
    s
}

/// Fig. codec-analysis (a): one bar per method, pooled MAE per joint in degrees.
pub(crate) fn methods_svg(methods: &[(String, f64)]) -> String {
    let (w, h) = (520.0f64, 320.0f64);
    let (left, right, top, bottom) = (60.0, 20.0, 30.0, 60.0);
    let y_max = methods.iter().map(|m| m.1).filter(|v| v.is_finite()).fold(0.0f64, f64::max).max(1e-6) * 1.15;
    let py = |y: f64| top + (1.0 - y / y_max) * (h - top - bottom);
    let slot = (w - left - right) / methods.len().max(1) as f64;
    let mut s = svg_open(w, h, "Hand compression methods: validation MAE");
    let _ = writeln!(s, r#"<line x1="{left}" y1="{top}" x2="{left}" y2="{}" stroke="black"/>"#, h - bottom);
    for k in 0..=4 {
        let y = y_max * k as f64 / 4.0;
        let _ = writeln!(s, r#"<text x="{}" y="{}" text-anchor="end">{y:.2}</text>"#, left - 6.0, py(y) + 4.0);
    }
    for (i, (name, mae)) in methods.iter().enumerate() {
        let x = left + slot * (i as f64 + 0.2);
        let _ = writeln!(
            s,
            r##"<rect x="{x:.1}" y="{:.1}" width="{:.1}" height="{:.1}" fill="#1f77b4"/><text x="{:.1}" y="{:.1}" text-anchor="middle">{mae:.2}</text><text x="{:.1}" y="{}" text-anchor="middle">{}</text>"##,
            py(*mae),
            slot * 0.6,
            (h - bottom - py(*mae)).max(0.0),
            x + slot * 0.3,
            py(*mae) - 4.0,
            x + slot * 0.3,
            h - bottom + 18.0,
            name.replace('_', " ")
        );
    }
    let _ = writeln!(
        s,
        r#"<text x="14" y="{}" transform="rotate(-90 14 {})" text-anchor="middle">MAE per joint (deg)</text>"#,
        h / 2.0,
        h / 2.0
    );
    s.push_str("</svg>\n");
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn svg_has_both_series() {
        let pts = [6, 9, 12].map(|width| SweepPoint { width, codec_deg: 12.0 / width as f64, pca_deg: 2.0 });
        let svg = sweep_svg(&pts);
        assert!(svg.starts_with("<svg") && svg.trim_end().ends_with("</svg>"));
        assert_eq!(svg.matches("<polyline").count(), 2);
        assert_eq!(svg.matches("<circle").count(), 6);
        let bars = methods_svg(&[("frame_pca".into(), 2.0), ("chunk_transformer".into(), 1.5)]);
        assert_eq!(bars.matches("<rect").count(), 3, "the background and two bars");
        assert!(bars.contains("chunk transformer"));
    }
}
