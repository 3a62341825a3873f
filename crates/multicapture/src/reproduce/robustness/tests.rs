use super::*;
use ndarray::{Array2, Array3, Array4};

#[test]
fn interval_epe_compares_the_step_with_the_flow_at_the_point() {
    // 3 captures on 4x5; every point moves (0, +1) from capture 2 to 3.
    let mut d = Array4::<f32>::zeros((3, 4, 5, 2));
    for r in 0..4 {
        for c in 0..5 {
            d[[1, r, c, 1]] = 1.0;
            d[[2, r, c, 1]] = 2.0;
        }
    }
    // flow (right, down) = (1, 0) everywhere: exact
    let mut flow = Array3::<f32>::zeros((4, 5, 2));
    flow.slice_mut(ndarray::s![.., .., 0]).fill(1.0);
    let none = Array2::from_elem((4, 5), false);
    let (e, z) = interval_endpoint_error(d.view(), &flow, &none, 1);
    assert_eq!(e, 0.0);
    assert_eq!(z, 1.0);
    // a flow of (0, 1) (down) instead: off by sqrt(2)
    let mut down = Array3::<f32>::zeros((4, 5, 2));
    down.slice_mut(ndarray::s![.., .., 1]).fill(1.0);
    let (e, _) = interval_endpoint_error(d.view(), &down, &none, 1);
    assert!((e - 2f64.sqrt()).abs() < 1e-12, "{e}");
    // masked pixels and points pushed off the sensor are left out: with
    // every pixel masked nothing is scored
    let all = Array2::from_elem((4, 5), true);
    assert!(interval_endpoint_error(d.view(), &flow, &all, 1).0.is_nan());
    // the flow is read at the point's position during the first capture of
    // the interval (column c + 1), not at the capture-1 pixel
    let mut shifted = flow.clone();
    for r in 0..4 {
        shifted[[r, 0, 0]] = 50.0; // column 0 is never a position at capture 2
    }
    assert_eq!(interval_endpoint_error(d.view(), &shifted, &none, 1).0, 0.0);
    // no interval past the last capture
    assert!(
        interval_endpoint_error(d.view(), &flow, &none, 2)
            .0
            .is_nan()
    );
}

#[test]
fn z_std_is_one_for_honest_errors_and_scales_with_a_wrong_sigma() {
    use rand::SeedableRng;
    use rand_distr::{Distribution, Normal};
    let mut rng = rand::rngs::StdRng::seed_from_u64(5);
    let normal = Normal::new(0.0, 2.0).unwrap();
    let truth = Array2::<f32>::from_elem((200, 200), 50.0);
    let image = truth.mapv(|t| t + normal.sample(&mut rng) as f32);
    let honest = Array2::<f32>::from_elem((200, 200), 4.0);
    // 40000 samples: the sample std's standard error is 1/sqrt(2 * 40000)
    // = 0.0035; 5 of them
    let z = z_std(image.view(), truth.view(), honest.view());
    assert!((z - 1.0).abs() < 0.018, "{z}");
    let half = Array2::<f32>::from_elem((200, 200), 1.0);
    let z = z_std(image.view(), truth.view(), half.view());
    assert!((z - 2.0).abs() < 0.036, "{z}");
    // pixels without a finite positive variance are left out
    let mut gaps = honest.clone();
    gaps[[0, 0]] = f32::INFINITY;
    gaps[[0, 1]] = 0.0;
    assert!((z_std(image.view(), truth.view(), gaps.view()) - 1.0).abs() < 0.018);
}

#[test]
fn changing_pixels_are_those_the_scene_changes_by_more_than_the_bound() {
    // two frames of a 6x6 scene; the right half brightens by 20 levels
    let a = Array2::<f64>::from_elem((6, 6), 100.0);
    let mut b = a.clone();
    b.slice_mut(ndarray::s![.., 3..]).fill(120.0);
    let mut c = a.clone();
    c.slice_mut(ndarray::s![.., 3..])
        .fill(100.0 + CHANGE_LEVELS - 1.0);
    let sensor = SensorConfig {
        captures: 2,
        noise: false,
        adc_bits: None,
        ..SensorConfig::default()
    };
    let epl = sensor.electrons_per_level();
    let sim = simulate_frames(
        &[a.clone(), b],
        Window::whole(6, 6),
        None,
        &sensor,
        &NoProgress,
    )
    .unwrap();
    let m = changing_pixels(&sim.stack, epl);
    for ((_, c), &v) in m.indexed_iter() {
        assert_eq!(v, c >= 3);
    }
    let sim = simulate_frames(&[a, c], Window::whole(6, 6), None, &sensor, &NoProgress).unwrap();
    assert!(!changing_pixels(&sim.stack, epl).iter().any(|&v| v));
}

fn tiny_video_dir() -> tempfile::TempDir {
    // three frames of a textured 40x48 scene moving 1 px right per frame
    let dir = tempfile::tempdir().unwrap();
    let seq = dir.path().join("video").join("tiny");
    std::fs::create_dir_all(&seq).unwrap();
    for k in 0..3usize {
        let img = image::GrayImage::from_fn(48, 40, |x, y| {
            let x = x as i64 - k as i64;
            image::Luma([(((x * 7 + (y as i64) * 13) % 50) * 4 + 30) as u8])
        });
        img.save(seq.join(format!("frame_{k:03}.png"))).unwrap();
    }
    // a file that is not a frame must be ignored
    image::GrayImage::new(48, 40)
        .save(seq.join("occlusions_frame_001.png"))
        .unwrap();
    dir
}

const TINY: VideoSequence = VideoSequence {
    name: "tiny",
    what: "a test pattern",
    skip_top_rows: 1,
    flow: None,
};

#[test]
fn a_small_report_runs_scores_every_row_and_writes_the_stacks() {
    let data = tiny_video_dir();
    let stacks = tempfile::tempdir().unwrap();
    let cfg = RobustnessConfig {
        videos: vec![TINY],
        video_photons: vec![30.0],
        cases: vec![SyntheticCase::WholePixel],
        scenes: vec![SYNTHETIC_SCENES[0]],
        stacks_dir: Some(stacks.path().to_path_buf()),
        ..RobustnessConfig::standard(data.path(), 2)
    };
    let report = run_robustness(&cfg, &NoProgress).unwrap();
    assert_eq!(report.cells.len(), 2);
    let video = &report.cells[0];
    assert_eq!(video.captures, 3);
    assert_eq!(video.size, (39, 48));
    assert!(video.psnr(ORACLE).is_none(), "no oracle on video");
    for r in [AUTO, 2, 3, 4, 5] {
        assert!(video.psnr(r).is_some_and(|s| s.mean.is_finite()), "row {r}");
    }
    assert!(video.z_std(AUTO).is_some());
    assert!(video.epe().is_none(), "no flow, no EPE");
    let synth = &report.cells[1];
    assert!(synth.psnr(ORACLE).is_some());
    let (e, z) = synth.epe().unwrap();
    assert!(
        e.mean < z.mean,
        "auto's field beats the zero field: {e:?} {z:?}"
    );
    // the stacks the peer reads, with their changing masks
    for cell in &report.cells {
        for seed in 1..=2 {
            let name = cell.stack_name(seed);
            for ext in ["npy", "json", "truth.npy", "changing.npy"] {
                assert!(
                    stacks.path().join(format!("{name}.{ext}")).is_file(),
                    "{name}.{ext}"
                );
            }
        }
    }
    // the tables name every cell and the targets
    let md = report.to_markdown();
    assert!(md.contains("tiny (48x39x3)"), "{md}");
    assert!(md.contains("Targets:"), "{md}");
    let json: serde_json::Value = serde_json::from_str(&report.to_json().unwrap()).unwrap();
    assert!(json["video/tiny@30"]["rows"]["auto + blue"]["psnr_db"]["mean"].is_number());
    assert!(json["whole-pixel/dead-leaves@5"]["rows"]["oracle + blue"].is_object());
}

#[test]
fn peer_results_enter_the_targets() {
    let data = tiny_video_dir();
    let mut peer = PeerResults::new();
    let cfg = RobustnessConfig {
        videos: vec![],
        cases: vec![SyntheticCase::Static],
        scenes: vec![SYNTHETIC_SCENES[0]],
        ..RobustnessConfig::standard(data.path(), 1)
    };
    let name = stack_name(
        &CellKind::Synthetic(SyntheticCase::Static, SYNTHETIC_SCENES[0]),
        5.0,
        1,
    );
    peer.insert(
        name,
        PeerScore {
            psnr_db: 99.0,
            rmse: 0.01,
            changing_mse: None,
        },
    );
    let report = run_robustness(
        &RobustnessConfig {
            peer: Some(peer),
            ..cfg
        },
        &NoProgress,
    )
    .unwrap();
    let targets = report.cells[0].targets();
    let (_, t) = targets
        .iter()
        .find(|(n, _)| *n == "auto + blue at or above the flow merge")
        .expect("the peer target is there");
    assert!(!t.pass, "a peer at 99 dB is not beaten: {}", t.detail);
    assert!(report.to_markdown().contains(PEER_ROW));
}

#[test]
fn missing_inputs_are_named() {
    let dir = tempfile::tempdir().unwrap();
    let err = run_robustness(&RobustnessConfig::standard(dir.path(), 1), &NoProgress)
        .unwrap_err()
        .to_string();
    assert!(err.contains("middlebury_rubberwhale"), "{err}");
    let bad = std::env::temp_dir().join("no-such-peer-file.json");
    assert!(read_peer_results(&bad).is_err());
}
