//! Curves with a 0..1 value on y (a success rate over transitions, the share of a carry still to
//! go over milliseconds) as PNG and as SVG. The PNG is drawn by a tiny rasteriser (no fonts: the
//! axes are 0..max x and 0..1 with grid lines every 0.25 and every 1000 x units); the SVG carries
//! the same curves with labels.

use std::path::Path;

/// One curve: its name, an RGB colour, whether it is a mean (drawn thick), and its points.
#[derive(Clone, Debug, PartialEq)]
pub(crate) struct Curve {
    pub name: String,
    pub rgb: [u8; 3],
    pub thick: bool,
    pub points: Vec<(f64, f64)>,
}

const W: usize = 720;
const H: usize = 420;
const MARGIN: usize = 40;

struct Canvas {
    rgb: Vec<u8>,
}

impl Canvas {
    fn put(&mut self, x: i64, y: i64, c: [u8; 3]) {
        if (0..W as i64).contains(&x) && (0..H as i64).contains(&y) {
            let i = (y as usize * W + x as usize) * 3;
            self.rgb[i..i + 3].copy_from_slice(&c);
        }
    }

    /// A straight line, `width` pixels wide (DDA).
    fn line(&mut self, (x0, y0): (f64, f64), (x1, y1): (f64, f64), c: [u8; 3], width: i64) {
        let n = (x1 - x0).abs().max((y1 - y0).abs()).ceil().max(1.0) as usize;
        for k in 0..=n {
            let t = k as f64 / n as f64;
            let (x, y) = ((x0 + t * (x1 - x0)).round() as i64, (y0 + t * (y1 - y0)).round() as i64);
            for dx in -(width / 2)..=(width / 2) {
                for dy in -(width / 2)..=(width / 2) {
                    self.put(x + dx, y + dy, c);
                }
            }
        }
    }
}

fn x_max(curves: &[Curve]) -> f64 {
    curves.iter().flat_map(|c| c.points.iter().map(|p| p.0)).fold(1.0, f64::max)
}

fn to_px(x: f64, y: f64, xmax: f64) -> (f64, f64) {
    let pw = (W - 2 * MARGIN) as f64;
    let ph = (H - 2 * MARGIN) as f64;
    (MARGIN as f64 + x / xmax * pw, (H - MARGIN) as f64 - y.clamp(0.0, 1.0) * ph)
}

/// Write the curves as an RGB PNG.
pub(crate) fn write_png(path: &Path, curves: &[Curve]) -> anyhow::Result<()> {
    let mut canvas = Canvas { rgb: vec![255; W * H * 3] };
    let xmax = x_max(curves);
    let grid = [220, 220, 220];
    for k in 0..=4 {
        let y = k as f64 / 4.0;
        canvas.line(to_px(0.0, y, xmax), to_px(xmax, y, xmax), grid, 1);
    }
    let mut x = 0.0;
    while x <= xmax {
        canvas.line(to_px(x, 0.0, xmax), to_px(x, 1.0, xmax), grid, 1);
        x += 1000.0;
    }
    canvas.line(to_px(0.0, 0.0, xmax), to_px(xmax, 0.0, xmax), [0, 0, 0], 1);
    canvas.line(to_px(0.0, 0.0, xmax), to_px(0.0, 1.0, xmax), [0, 0, 0], 1);
    // Thin curves first so the means stay on top.
    for curve in curves.iter().filter(|c| !c.thick).chain(curves.iter().filter(|c| c.thick)) {
        for w in curve.points.windows(2) {
            canvas.line(
                to_px(w[0].0, w[0].1, xmax),
                to_px(w[1].0, w[1].1, xmax),
                curve.rgb,
                if curve.thick { 3 } else { 1 },
            );
        }
    }
    let file = std::fs::File::create(path)?;
    let mut encoder = png::Encoder::new(std::io::BufWriter::new(file), W as u32, H as u32);
    encoder.set_color(png::ColorType::Rgb);
    encoder.set_depth(png::BitDepth::Eight);
    encoder.write_header()?.write_image_data(&canvas.rgb)?;
    Ok(())
}

/// The same curves as SVG, with axis labels and a legend.
pub(crate) fn svg(title: &str, x_label: &str, curves: &[Curve]) -> String {
    let xmax = x_max(curves);
    let mut s = format!(
        "<svg xmlns=\"http://www.w3.org/2000/svg\" width=\"{W}\" height=\"{H}\" font-family=\"sans-serif\" font-size=\"12\">\n\
         <rect width=\"100%\" height=\"100%\" fill=\"white\"/>\n<text x=\"{MARGIN}\" y=\"20\">{title}</text>\n"
    );
    for k in 0..=4 {
        let (x0, y) = to_px(0.0, k as f64 / 4.0, xmax);
        let (x1, _) = to_px(xmax, 0.0, xmax);
        s += &format!(
            "<line x1=\"{x0}\" y1=\"{y}\" x2=\"{x1}\" y2=\"{y}\" stroke=\"#ddd\"/><text x=\"4\" y=\"{}\">{:.2}</text>\n",
            y + 4.0,
            k as f64 / 4.0
        );
    }
    let (_, ybase) = to_px(0.0, 0.0, xmax);
    s += &format!("<text x=\"{}\" y=\"{}\">{x_label}</text>\n", W / 2, ybase + 30.0);
    for (i, c) in curves.iter().enumerate() {
        let pts: Vec<String> =
            c.points.iter().map(|p| to_px(p.0, p.1, xmax)).map(|(x, y)| format!("{x:.1},{y:.1}")).collect();
        let color = format!("rgb({},{},{})", c.rgb[0], c.rgb[1], c.rgb[2]);
        let width = if c.thick { 3 } else { 1 };
        s += &format!(
            "<polyline fill=\"none\" stroke=\"{color}\" stroke-width=\"{width}\" points=\"{}\"/>\n",
            pts.join(" ")
        );
        if c.thick {
            s += &format!("<text x=\"{}\" y=\"{}\" fill=\"{color}\">{}</text>\n", W - 220, 40 + 16 * i, c.name);
        }
    }
    s + "</svg>\n"
}
