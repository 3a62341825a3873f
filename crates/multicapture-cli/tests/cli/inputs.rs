//! Stacks from other sources with an explicit sidecar (`--meta`): a
//! multi-page TIFF and a folder of single-frame images. Each must give the
//! same reconstruction, bit for bit, as the `.npy` it was made from. And
//! scenes from other sources: an RGB TIFF as a colour scene.

use std::path::Path;

use ndarray::{Array3, Axis};

use crate::util::{fails, ok, simulate};

fn frames_of(npy: &Path) -> Array3<f32> {
    let loaded = multicapture::io::stack_file::read_stack(npy, None).unwrap();
    loaded.stack.into_parts().0
}

fn write_multipage_f32(path: &Path, frames: &Array3<f32>) {
    let (_, rows, cols) = frames.dim();
    let file = std::fs::File::create(path).unwrap();
    let mut enc = tiff::encoder::TiffEncoder::new(std::io::BufWriter::new(file)).unwrap();
    for frame in frames.axis_iter(Axis(0)) {
        let page: Vec<f32> = frame.iter().copied().collect();
        enc.write_image::<tiff::encoder::colortype::Gray32Float>(cols as u32, rows as u32, &page)
            .unwrap();
    }
}

#[test]
fn multipage_tiff_and_frame_folder_match_the_npy() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    // 10 captures = 11 frames, so frame10 must sort after frame9, not after frame1.
    simulate(d, "s", &["--motion", "linear:2,2", "--captures", "10"]);
    let frames = frames_of(&d.join("s.npy"));
    // After CDS the codes can be negative: f32 TIFF pages and frames hold
    // them exactly.
    assert!(frames.iter().any(|&v| v < 0.0));

    write_multipage_f32(&d.join("stack.tif"), &frames);
    std::fs::create_dir(d.join("frames")).unwrap();
    for (k, frame) in frames.axis_iter(Axis(0)).enumerate() {
        let path = d.join("frames").join(format!("frame{k}.tif"));
        multicapture::io::image_file::write_image(&path, &frame.to_owned()).unwrap();
    }

    let reference = |estimator: &str, motion: &str| -> Vec<u8> {
        let out = format!("ref_{estimator}_{motion}.npy");
        ok(
            d,
            &[
                "reconstruct",
                "s.npy",
                "--estimator",
                estimator,
                "--motion",
                motion,
                "--quiet",
                "--out",
                &out,
            ],
        );
        std::fs::read(d.join(out)).unwrap()
    };
    for (estimator, motion) in [("blue", "oracle"), ("paper", "paper"), ("liu", "none")] {
        let want = reference(estimator, motion);
        for input in ["stack.tif", "frames"] {
            let out = format!("{}_{estimator}_{motion}.npy", input.replace('.', "_"));
            ok(
                d,
                &[
                    "reconstruct",
                    input,
                    "--meta",
                    "s.json",
                    "--estimator",
                    estimator,
                    "--motion",
                    motion,
                    "--quiet",
                    "--out",
                    &out,
                ],
            );
            assert!(
                std::fs::read(d.join(&out)).unwrap() == want,
                "{input} {estimator} {motion}: differs from the .npy"
            );
        }
    }

    for input in ["stack.tif", "frames"] {
        let info = ok(d, &["info", input, "--meta", "s.json"]).stdout;
        assert!(
            info.contains("(11, 24, 24)") && info.contains("10 captures"),
            "{info}"
        );
        // Without --meta: one line saying how to give it.
        fails(d, &["info", input], &["--meta"]);
    }
    // Evaluate against the truth named by the explicit sidecar.
    ok(
        d,
        &[
            "evaluate",
            "stack_tif_blue_oracle.npy",
            "--truth",
            "s.json",
            "--json",
        ],
    );

    // Writing into the frame folder would add a frame: refused.
    fails(
        d,
        &[
            "reconstruct",
            "frames",
            "--meta",
            "s.json",
            "--out",
            "frames/out.tif",
        ],
        &["frames/out.tif", "inside the input frame folder"],
    );
    // The multi-page TIFF is an input: not to be overwritten.
    fails(
        d,
        &[
            "reconstruct",
            "stack.tif",
            "--meta",
            "s.json",
            "--out",
            "stack.tif",
        ],
        &["also an input"],
    );
    // A frame of another size in the folder.
    multicapture::io::image_file::write_image(
        &d.join("frames").join("frame11.tif"),
        &ndarray::Array2::zeros((20, 24)),
    )
    .unwrap();
    fails(
        d,
        &["info", "frames", "--meta", "s.json"],
        &["frame11.tif", "20x24", "24x24"],
    );
}

/// `simulate --scene RGB.tif --cfa`: a 16-bit RGB TIFF is a colour scene
/// (levels divided by 257, as for gray), with the RGB truth it gives; a
/// gray PNG is the same scene in every channel.
#[test]
fn rgb_tiff_scenes_simulate_in_colour() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    let (w, h) = (16u32, 12u32);
    let levels: Vec<u16> = (0..w * h * 3).map(|v| (v * 37 % 200 + 20) as u16).collect();
    let raw: Vec<u16> = levels.iter().map(|v| v * 257).collect();
    {
        let f = std::fs::File::create(dir.join("scene.tif")).unwrap();
        let mut enc = tiff::encoder::TiffEncoder::new(f).unwrap();
        enc.write_image::<tiff::encoder::colortype::RGB16>(w, h, &raw)
            .unwrap();
    }
    let args = [
        "simulate",
        "--scene",
        "scene.tif",
        "--cfa",
        "GRBG",
        "--captures",
        "4",
        "--out",
        "c.npy",
        "--quiet",
    ];
    ok(dir, &args);
    let meta = crate::util::sidecar(dir, "c");
    assert_eq!(meta["cfa"], "GRBG");
    let truth = crate::util::read_npy(&dir.join("c.truth_rgb.npy"));
    assert_eq!(truth.shape(), &[h as usize, w as usize, 3]);
    for (t, l) in truth.iter().zip(&levels) {
        assert_eq!(*t, f32::from(*l), "the truth is the scene (no motion)");
    }
    // a TIFF that is no image is one clear line
    std::fs::write(dir.join("bad.tif"), b"II*\0 no more").unwrap();
    fails(
        dir,
        &[
            "simulate", "--scene", "bad.tif", "--cfa", "RGGB", "--out", "b.npy",
        ],
        &["bad.tif", "TIFF"],
    );
}

/// `simulate --scene-frames DIR --cfa`: RGB frames, one per capture, make a
/// colour stack whose RGB truth is frame 1 and which reconstructs to RGB;
/// frames take no motion.
#[test]
fn colour_scene_frames_simulate_and_reconstruct() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    std::fs::create_dir(dir.join("frames")).unwrap();
    let (w, h) = (20u32, 14u32);
    let frame = |k: u32| -> Vec<u8> {
        (0..w * h * 3)
            .map(|v| ((v * 13 + k * 9) % 180 + 30) as u8)
            .collect()
    };
    for k in 0..4u32 {
        let f = std::fs::File::create(dir.join(format!("frames/f{}.tif", k + 1))).unwrap();
        let mut enc = tiff::encoder::TiffEncoder::new(f).unwrap();
        enc.write_image::<tiff::encoder::colortype::RGB8>(w, h, &frame(k))
            .unwrap();
    }
    let frame1 = frame(0);
    let sim = [
        "simulate",
        "--scene-frames",
        "frames",
        "--cfa",
        "RGGB",
        "--captures",
        "4",
        "--out",
        "c.npy",
        "--quiet",
    ];
    ok(dir, &sim);
    let truth = crate::util::read_npy(&dir.join("c.truth_rgb.npy"));
    assert_eq!(truth.shape(), &[h as usize, w as usize, 3]);
    for ((r, c, ch), v) in truth.indexed_iter().map(|(i, v)| ((i[0], i[1], i[2]), v)) {
        assert_eq!(*v, f32::from(frame1[(r * w as usize + c) * 3 + ch]));
    }
    ok(
        dir,
        &[
            "reconstruct",
            "c.npy",
            "--motion",
            "none",
            "--out",
            "c.rec.npy",
            "--quiet",
        ],
    );
    let rgb = crate::util::read_npy(&dir.join("c.rec.npy"));
    assert_eq!(rgb.shape(), &[h as usize, w as usize, 3]);
    let mut moving = sim.to_vec();
    moving.extend(["--motion", "linear:1,1"]);
    fails(dir, &moving, &["--motion", "scene frames", "no motion"]);
}
