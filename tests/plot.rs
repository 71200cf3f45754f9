use std::path::PathBuf;

use i2uv::cpu::Rng;
use i2uv::train::plot::{
    glyph, render_plot, write_loss_plot, write_plot, Panel, Series, PALETTE, PANEL_HEIGHT, WIDTH,
};

fn out_dir() -> PathBuf {
    let d = std::env::temp_dir().join(format!("i2uv-plot-test-{}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// Noisy, decaying training losses over `steps`.
fn losses(rng: &mut Rng, steps: usize, start: f64, rate: f64) -> Vec<(f64, f64)> {
    (0..steps)
        .map(|i| {
            let t = i as f64;
            let noise = 1.0 + 0.25 * (rng.next_f64() - 0.5);
            (t, (start * (-rate * t).exp() + 0.01) * noise)
        })
        .collect()
}

/// Removes a written picture unless I2UV_KEEP_PLOTS is set (to look at them).
fn done(path: &std::path::Path) {
    if std::env::var_os("I2UV_KEEP_PLOTS").is_none() {
        let _ = std::fs::remove_file(path);
    }
}

fn count_colour(img: &image::RgbImage, c: [u8; 3]) -> usize {
    img.pixels().filter(|p| p.0 == c).count()
}

#[test]
fn loss_plot_is_written_and_shows_every_series() {
    let mut rng = Rng::new(3);
    let series = vec![
        Series::new("E_UV", losses(&mut rng, 3000, 0.3, 1.5e-3), PALETTE[0]),
        Series::new("E_grad", losses(&mut rng, 3000, 0.05, 1e-3), PALETTE[1]),
        Series::new("E_verts", losses(&mut rng, 3000, 0.2, 2e-3), PALETTE[2]),
        Series::new("total", losses(&mut rng, 3000, 0.6, 1.5e-3), PALETTE[3]),
    ];
    // Its own directory: the other tests write theirs concurrently.
    let dir = out_dir().join("loss-only");
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("loss.png");
    write_loss_plot(&path, "i2uv small: training losses", &series, &[]).unwrap();
    let img = image::open(&path).unwrap().to_rgb8();
    assert_eq!(img.dimensions(), (WIDTH, 44 + PANEL_HEIGHT));
    for s in &series {
        let n = count_colour(&img, s.color);
        assert!(n > 200, "{}: {n} pixels of {:?}", s.name, s.color);
    }
    // Text (dark) is there: title, tick labels, legend.
    assert!(count_colour(&img, [30, 30, 30]) > 1000);
    // No temporary file is left beside it.
    let names: Vec<String> = std::fs::read_dir(path.parent().unwrap())
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    assert!(names.iter().all(|n| !n.contains(".tmp")), "{names:?}");
    done(&path);
}

#[test]
fn two_panels_with_validation_error() {
    let mut rng = Rng::new(4);
    let val: Vec<(f64, f64)> = (0..=10)
        .map(|i| {
            (
                i as f64 * 500.0,
                40.0 * (-0.25 * i as f64).exp() + 8.0 + rng.next_f64(),
            )
        })
        .collect();
    let panels = vec![
        Panel {
            title: "losses".into(),
            x_label: "step".into(),
            y_label: "L1 (log)".into(),
            log_y: true,
            series: vec![
                Series::new("train", losses(&mut rng, 5000, 0.5, 8e-4), PALETTE[0]),
                Series::new(
                    "val",
                    val.iter().map(|p| (p.0, p.1 / 100.0)).collect(),
                    PALETTE[1],
                ),
            ],
        },
        Panel {
            title: "validation".into(),
            x_label: "step".into(),
            y_label: "error (mm)".into(),
            log_y: false,
            series: vec![
                Series::new("MPJPE", val.clone(), PALETTE[2]),
                Series::new(
                    "MPVPE",
                    val.iter().map(|p| (p.0, p.1 * 0.9)).collect(),
                    PALETTE[3],
                ),
            ],
        },
    ];
    let path = out_dir().join("panels.png");
    write_plot(&path, "training run", &panels).unwrap();
    let img = image::open(&path).unwrap().to_rgb8();
    assert_eq!(img.dimensions(), (WIDTH, 44 + 2 * PANEL_HEIGHT));
    for c in &PALETTE[..4] {
        assert!(count_colour(&img, *c) > 50, "{c:?}");
    }
    done(&path);
}

#[test]
fn degenerate_inputs_do_not_panic() {
    let cases: Vec<(bool, Vec<Series>)> = vec![
        (true, vec![]),
        (true, vec![Series::new("empty", vec![], PALETTE[0])]),
        (true, vec![Series::new("one", vec![(5.0, 0.3)], PALETTE[0])]),
        (
            false,
            vec![Series::new("one", vec![(0.0, 0.0)], PALETTE[0])],
        ),
        (
            true,
            vec![Series::new(
                "flat",
                vec![(0.0, 1.0), (1.0, 1.0), (2.0, 1.0)],
                PALETTE[1],
            )],
        ),
        (
            true,
            vec![Series::new(
                "bad values",
                vec![
                    (0.0, f64::NAN),
                    (1.0, -1.0),
                    (2.0, 0.0),
                    (f64::INFINITY, 1.0),
                    (3.0, 2.0),
                    (4.0, 1e-12),
                    (5.0, 1e12),
                ],
                PALETTE[2],
            )],
        ),
        (
            false,
            vec![Series::new(
                "negative",
                vec![(-3.0, -5.0), (-1.0, -1e-9), (2.0, 3e7)],
                PALETTE[3],
            )],
        ),
        (
            true,
            vec![Series::new(
                "narrow",
                vec![(0.0, 0.31), (1.0, 0.33), (2.0, 0.32)],
                PALETTE[4],
            )],
        ),
        (
            true,
            vec![Series::new("", vec![(0.0, 0.31), (1e9, 0.33)], PALETTE[4])],
        ),
    ];
    let dir = out_dir();
    for (i, (log_y, series)) in cases.into_iter().enumerate() {
        let panel = Panel {
            title: String::new(),
            x_label: "x".into(),
            y_label: "y".into(),
            log_y,
            series,
        };
        let img = render_plot("degenerate: éü", std::slice::from_ref(&panel));
        assert_eq!(img.width(), WIDTH);
        let path = dir.join(format!("degenerate-{i}.png"));
        write_plot(&path, "degenerate", &[panel]).unwrap();
        done(&path);
    }
    // No panels at all still gives a picture.
    assert_eq!(render_plot("nothing", &[]).height(), 44 + PANEL_HEIGHT);
    // A single point is visible as a dot.
    let img = render_plot(
        "",
        &[Panel {
            title: String::new(),
            x_label: String::new(),
            y_label: String::new(),
            log_y: true,
            series: vec![Series::new("p", vec![(1.0, 2.0)], [250, 0, 250])],
        }],
    );
    assert!(count_colour(&img, [250, 0, 250]) > 20);
    // Writing into a missing directory is an error, not a panic.
    let bad = out_dir().join("no/such/dir/x.png");
    assert!(write_loss_plot(&bad, "x", &[], &[]).is_err());
}

#[test]
fn font_has_the_characters_the_plots_use() {
    let unknown = glyph('\u{1}');
    for c in "0123456789.-+e:_()/%=ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz".chars() {
        assert_ne!(glyph(c), unknown, "{c:?}");
        assert!(glyph(c).iter().any(|&r| r != 0), "{c:?}");
        assert!(glyph(c).iter().all(|&r| r < 32), "{c:?}");
    }
    assert_eq!(glyph(' '), [0; 9]);
}
