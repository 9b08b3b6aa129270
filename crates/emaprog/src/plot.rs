//! Line charts written as SVG or PNG, with an embedded font so output is the same on every
//! machine (no system font lookup).

use plotters::prelude::*;
use std::path::Path;
use std::sync::Once;

/// DejaVu Sans (Bitstream Vera licence, `assets/DejaVuSans.LICENSE`).
static FONT: &[u8] = include_bytes!("../assets/DejaVuSans.ttf");
static REGISTER: Once = Once::new();

/// Errors while drawing.
#[derive(Debug, thiserror::Error)]
pub enum PlotError {
    /// The file name does not end in a known image format.
    #[error("plot file {path:?} must end in .svg or .png")]
    UnknownFormat {
        /// The rejected path.
        path: String,
    },
    /// A series without finite points.
    #[error("chart {title:?} has no finite data to draw")]
    NoData {
        /// Chart title.
        title: String,
    },
    /// The drawing backend failed (e.g. the file could not be written).
    #[error("drawing {path:?} failed: {message}")]
    Backend {
        /// Target path.
        path: String,
        /// Backend message.
        message: String,
    },
}

/// How a series is drawn.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Mark {
    /// A continuous line.
    Line,
    /// A line through circles at the data points.
    LineWithDots,
    /// Circles only.
    Dots,
}

/// One named series of (x, y) points.
#[derive(Debug, Clone)]
pub struct Series {
    /// Legend label.
    pub name: String,
    /// The data.
    pub points: Vec<(f64, f64)>,
    /// How it is drawn.
    pub mark: Mark,
}

impl Series {
    /// A series from parallel x and y slices.
    pub fn new(name: impl Into<String>, x: &[f64], y: &[f64], mark: Mark) -> Self {
        Self {
            name: name.into(),
            points: x.iter().copied().zip(y.iter().copied()).collect(),
            mark,
        }
    }
}

/// A chart: title, axis labels and its series.
#[derive(Debug, Clone)]
pub struct Chart {
    /// Title above the plot area.
    pub title: String,
    /// Horizontal axis label, with unit.
    pub x_label: String,
    /// Vertical axis label, with unit.
    pub y_label: String,
    /// The series, drawn in order with the palette's colours.
    pub series: Vec<Series>,
}

/// Ten distinct colours, since the complete case's plots have a series per k1..k8; the first six
/// are the original palette, so figures of up to six series look as they did.
const PALETTE: [RGBColor; 10] = [
    RGBColor(31, 119, 180),
    RGBColor(214, 39, 40),
    RGBColor(44, 160, 44),
    RGBColor(255, 127, 14),
    RGBColor(148, 103, 189),
    RGBColor(23, 190, 207),
    RGBColor(140, 86, 75),
    RGBColor(227, 119, 194),
    RGBColor(127, 127, 127),
    RGBColor(188, 189, 34),
];

impl Chart {
    /// Draws the chart to `path` (`.svg` or `.png`, 1000 × 560 pixels).
    pub fn save(&self, path: &Path) -> Result<(), PlotError> {
        register_font();
        let name = path.display().to_string();
        let extension = path
            .extension()
            .and_then(|e| e.to_str())
            .map(str::to_ascii_lowercase);
        let size = (1000, 560);
        // Drawn beside the target (with its extension, which picks the encoder), then moved
        // over it: a killed run never leaves half an image under the final name.
        let extension = match extension.as_deref() {
            Some(e @ ("svg" | "png")) => e.to_string(),
            _ => return Err(PlotError::UnknownFormat { path: name }),
        };
        let tmp = ema_nn::durable::temporary_sibling(path).with_extension(&extension);
        let drawn = if extension == "svg" {
            self.draw(SVGBackend::new(&tmp, size).into_drawing_area())
        } else {
            self.draw(BitMapBackend::new(&tmp, size).into_drawing_area())
        };
        let moved = drawn
            .map_err(|outcome| self.error(outcome, name.clone()))
            .and_then(|()| {
                std::fs::File::open(&tmp)
                    .and_then(|f| f.sync_all())
                    .and_then(|()| ema_nn::durable::rename_durably(&tmp, path))
                    .map_err(|e| PlotError::Backend {
                        path: name,
                        message: e.to_string(),
                    })
            });
        if moved.is_err() {
            let _ = std::fs::remove_file(&tmp);
        }
        moved
    }

    /// Renders into an in-memory SVG document (for self-contained HTML reports).
    pub fn to_svg_string(&self) -> Result<String, PlotError> {
        register_font();
        let mut svg = String::new();
        {
            let area = SVGBackend::with_string(&mut svg, (1000, 560)).into_drawing_area();
            self.draw(area)
                .map_err(|outcome| self.error(outcome, "<memory>".into()))?;
        }
        Ok(svg)
    }

    fn error(&self, outcome: DrawOutcome, path: String) -> PlotError {
        match outcome {
            DrawOutcome::NoData => PlotError::NoData {
                title: self.title.clone(),
            },
            DrawOutcome::Backend(message) => PlotError::Backend { path, message },
        }
    }

    fn bounds(&self) -> Option<((f64, f64), (f64, f64))> {
        let finite = self
            .series
            .iter()
            .flat_map(|s| s.points.iter())
            .filter(|(x, y)| x.is_finite() && y.is_finite());
        let mut bounds: Option<((f64, f64), (f64, f64))> = None;
        for &(x, y) in finite {
            let ((x0, x1), (y0, y1)) = bounds.get_or_insert(((x, x), (y, y)));
            *x0 = x0.min(x);
            *x1 = x1.max(x);
            *y0 = y0.min(y);
            *y1 = y1.max(y);
        }
        bounds.map(|((x0, x1), (y0, y1))| {
            let pad = |lo: f64, hi: f64| {
                let span = if hi > lo { hi - lo } else { lo.abs().max(1.0) };
                (lo - 0.05 * span, hi + 0.05 * span)
            };
            (pad(x0, x1), pad(y0, y1))
        })
    }

    fn draw<DB: DrawingBackend>(
        &self,
        area: DrawingArea<DB, plotters::coord::Shift>,
    ) -> Result<(), DrawOutcome>
    where
        DB::ErrorType: 'static,
    {
        let ((x0, x1), (y0, y1)) = self.bounds().ok_or(DrawOutcome::NoData)?;
        let backend = |e: DrawingAreaErrorKind<DB::ErrorType>| DrawOutcome::Backend(e.to_string());
        area.fill(&WHITE).map_err(backend)?;
        let mut chart = ChartBuilder::on(&area)
            .caption(&self.title, ("sans-serif", 22))
            .margin(14)
            .x_label_area_size(44)
            .y_label_area_size(64)
            .build_cartesian_2d(x0..x1, y0..y1)
            .map_err(backend)?;
        chart
            .configure_mesh()
            .x_desc(&self.x_label)
            .y_desc(&self.y_label)
            .label_style(("sans-serif", 14))
            .axis_desc_style(("sans-serif", 16))
            .light_line_style(RGBColor(235, 235, 235))
            .draw()
            .map_err(backend)?;
        for (index, series) in self.series.iter().enumerate() {
            let color = PALETTE[index % PALETTE.len()];
            let points: Vec<(f64, f64)> = series
                .points
                .iter()
                .copied()
                .filter(|(x, y)| x.is_finite() && y.is_finite())
                .collect();
            let legend = move |(x, y): (i32, i32)| {
                PathElement::new(vec![(x, y), (x + 20, y)], color.stroke_width(2))
            };
            if series.mark != Mark::Dots {
                chart
                    .draw_series(LineSeries::new(
                        points.clone(),
                        // Dense traces thin, so overlaid ones and the dots stay visible.
                        color.stroke_width(if series.mark == Mark::Line { 1 } else { 2 }),
                    ))
                    .map_err(backend)?
                    .label(series.name.as_str())
                    .legend(legend);
            }
            if series.mark != Mark::Line {
                let dots = chart
                    .draw_series(points.iter().map(|&p| Circle::new(p, 3, color.filled())))
                    .map_err(backend)?;
                if series.mark == Mark::Dots {
                    dots.label(series.name.as_str()).legend(legend);
                }
            }
        }
        chart
            .configure_series_labels()
            .label_font(("sans-serif", 14))
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK)
            .position(SeriesLabelPosition::UpperRight)
            .draw()
            .map_err(backend)?;
        area.present().map_err(backend)?;
        Ok(())
    }
}

/// Makes the embedded font known to plotters, once per process.
fn register_font() {
    REGISTER.call_once(|| {
        // The embedded font is a fixed, valid TrueType file, so registration cannot fail.
        let _ = plotters::style::register_font("sans-serif", FontStyle::Normal, FONT);
    });
}

enum DrawOutcome {
    NoData,
    Backend(String),
}

#[cfg(test)]
mod tests {
    use super::*;

    fn chart() -> Chart {
        let x: Vec<f64> = (0..50).map(|i| i as f64 * 0.01).collect();
        let y: Vec<f64> = x.iter().map(|v| v.sin()).collect();
        Chart {
            title: "test".into(),
            x_label: "t [s]".into(),
            y_label: "i [A]".into(),
            series: vec![
                Series::new("fine", &x, &y, Mark::Line),
                Series::new("coarse", &x, &y, Mark::Dots),
            ],
        }
    }

    #[test]
    fn writes_svg_and_png() {
        let dir = tempfile::tempdir().unwrap();
        let svg = dir.path().join("a.svg");
        chart().save(&svg).unwrap();
        let text = std::fs::read_to_string(&svg).unwrap();
        assert!(text.contains("<svg") && text.contains("coarse"));
        let png = dir.path().join("a.png");
        chart().save(&png).unwrap();
        assert_eq!(&std::fs::read(&png).unwrap()[1..4], b"PNG");
    }

    #[test]
    fn eight_series_get_eight_colours() {
        let x = [0.0, 1.0];
        let series = (0..8)
            .map(|k| Series::new(format!("k{}", k + 1), &x, &[0.0, k as f64], Mark::Line))
            .collect();
        let dir = tempfile::tempdir().unwrap();
        let svg = dir.path().join("k.svg");
        Chart { series, ..chart() }.save(&svg).unwrap();
        let text = std::fs::read_to_string(&svg).unwrap().to_ascii_uppercase();
        for RGBColor(r, g, b) in &PALETTE[..8] {
            let hex = format!("#{r:02X}{g:02X}{b:02X}");
            assert!(text.contains(&hex), "no series drawn in {hex}");
        }
    }

    #[test]
    fn rejects_unknown_format_and_empty_data() {
        let dir = tempfile::tempdir().unwrap();
        assert!(matches!(
            chart().save(&dir.path().join("a.jpg")),
            Err(PlotError::UnknownFormat { .. })
        ));
        let empty = Chart {
            series: vec![],
            ..chart()
        };
        assert!(matches!(
            empty.save(&dir.path().join("b.svg")),
            Err(PlotError::NoData { .. })
        ));
    }
}
