//! The fuzz targets: each turns one input (bytes) into files in a work
//! folder and calls one reader of the library, or the CLI's parser, the way
//! the commands do. A target returns a short description of the outcome
//! (`ok` or the error's message with its numbers and paths blanked out),
//! which the campaign uses to keep inputs that reach new outcomes. A panic,
//! an abort, an allocation over the cap or a hang is a crash.

use std::path::{Path, PathBuf};

use multicapture::io::{image_file, stack_file};
use multicapture::{NoProgress, pipeline};

use crate::generate;
use crate::mutate::split_parts;
use crate::rng::Rng;

/// One fuzz target.
pub struct Target {
    /// The name on the command line and in `regressions/`.
    pub name: &'static str,
    /// What it feeds and to which reader.
    pub about: &'static str,
    /// Makes a fresh, mostly valid input.
    pub generate: fn(&mut Rng) -> Vec<u8>,
    /// Runs the input; `work` is an empty-enough folder of the target's own.
    pub run: fn(&[u8], &Path) -> String,
    /// How many executions of the campaign go to this target, relative.
    pub weight: usize,
}

/// Every target, in the order the campaign runs them.
pub const TARGETS: &[Target] = &[
    Target {
        name: "npy",
        about: ".npy arrays of any header to read_image (2-D) and read_npy_f32",
        generate: |rng| generate::npy(rng, Some(2)),
        run: run_npy,
        weight: 3,
    },
    Target {
        name: "stack-npy",
        about: "a stack's .npy data, with a valid sidecar, to read_stack",
        generate: |rng| generate::npy(rng, Some(3)),
        run: run_stack_npy,
        weight: 3,
    },
    Target {
        name: "sidecar",
        about: "sidecar JSON (and the truth files and pixel maps it names) to read_stack",
        generate: |rng| generate::sidecar(rng, 4),
        run: run_sidecar,
        weight: 3,
    },
    Target {
        name: "tiff-stack",
        about: "multi-page TIFF stacks to read_stack",
        generate: generate::tiff,
        run: run_tiff_stack,
        weight: 2,
    },
    Target {
        name: "fits-stack",
        about: "up-the-ramp FITS files (3-D or 4-D, any BITPIX, keywords) to read_stack",
        generate: generate::fits,
        run: run_fits_stack,
        weight: 2,
    },
    Target {
        name: "frame-folder",
        about: "folders of three PNG/TIFF frames to read_stack",
        generate: |rng| {
            let parts: Vec<Vec<u8>> = (0..3)
                .map(|_| {
                    let png = rng.one_in(2);
                    let mut p = vec![u8::from(!png)];
                    p.extend(if png {
                        generate::png(rng)
                    } else {
                        generate::tiff(rng)
                    });
                    p
                })
                .collect();
            crate::mutate::join_parts(&parts)
        },
        run: run_frame_folder,
        weight: 2,
    },
    Target {
        name: "scene",
        about: "scene images (PNG, TIFF, anything the image crate sniffs) to simulate's load_image",
        generate: |rng| {
            if rng.one_in(2) {
                generate::png(rng)
            } else {
                generate::tiff(rng)
            }
        },
        run: run_scene,
        weight: 2,
    },
    Target {
        name: "motion-csv",
        about: "motion path CSVs to read_path_csv",
        generate: generate::csv,
        run: run_motion_csv,
        weight: 1,
    },
    Target {
        name: "image",
        about: "EXR, TIFF, PNG and NPY images to read_image (what evaluate reads)",
        generate: |rng| {
            let kind = rng.below(4) as u8;
            let mut out = vec![kind];
            out.extend(match kind {
                0 => generate::exr(rng),
                1 => generate::tiff(rng),
                2 => generate::png(rng),
                _ => generate::npy(rng, Some(2)),
            });
            out
        },
        run: run_image,
        weight: 3,
    },
    Target {
        name: "cli",
        about: "command lines to the CLI's parser, and their values to the library's value parsers",
        generate: generate::cli,
        run: run_cli,
        weight: 2,
    },
    Target {
        name: "reconstruct",
        about: "small stacks with any sensor numbers and pixel maps to pipeline::reconstruct, every estimator and motion",
        generate: generate::small_stack,
        run: run_reconstruct,
        weight: 1,
    },
];

/// The target called `name`.
pub fn target(name: &str) -> Option<&'static Target> {
    TARGETS.iter().find(|t| t.name == name)
}

/// An outcome for the corpus: `ok`, or the error's message with digits and
/// the work folder blanked out and cut to 80 characters.
fn outcome<T>(r: multicapture::Result<T>, work: &Path) -> String {
    match r {
        Ok(_) => "ok".to_string(),
        Err(e) => classify(&e.to_string(), work),
    }
}

fn classify(msg: &str, work: &Path) -> String {
    let msg = msg.replace(&work.display().to_string(), "W");
    let mut out = String::new();
    let mut last_digit = false;
    for c in msg.chars() {
        if c.is_ascii_digit() {
            if !last_digit {
                out.push('#');
            }
            last_digit = true;
        } else {
            out.push(c);
            last_digit = false;
        }
        if out.len() >= 80 {
            break;
        }
    }
    out
}

fn write(path: &Path, bytes: &[u8]) {
    // The work folder is ours; a failed write (disk full) would make every
    // outcome an I/O error, which the campaign's statistics show.
    let _ = std::fs::write(path, bytes);
}

/// A valid sidecar for a stack in DV with no ADC and no truth: what the
/// data targets read their arrays with.
pub const PLAIN_SIDECAR: &str = r#"{"format": "multicapture-stack", "version": 1, "mode": "nondestructive", "units": "dv", "tau_s": 0.01, "read_noise_e": 5.0, "gain_e_per_dv": 2.0, "adc_bits": null, "full_well_e": null, "cds_applied": true}"#;

fn run_npy(input: &[u8], work: &Path) -> String {
    let p = work.join("a.npy");
    write(&p, input);
    let a = outcome(image_file::read_image(&p), work);
    let b = outcome(image_file::read_npy_f32(&p), work);
    format!("{a} | {b}")
}

fn run_stack_npy(input: &[u8], work: &Path) -> String {
    let p = work.join("s.npy");
    write(&p, input);
    write(&work.join("s.json"), PLAIN_SIDECAR.as_bytes());
    outcome(stack_file::read_stack(&p, None), work)
}

fn run_fits_stack(input: &[u8], work: &Path) -> String {
    let p = work.join("r.fits");
    write(&p, input);
    let _ = std::fs::remove_file(work.join("r.json"));
    outcome(stack_file::read_stack_uncalibrated(&p, None), work)
}

/// Writes the files a sidecar of the `sidecar` target may name: a valid
/// 5x3x4 stack `s.npy`, its truth `s.truth.npy`, a motion field and pixel
/// maps (`s.prnu.npy`, `s.dsnu.npy`, and a map of the wrong size).
fn stack_files(work: &Path) -> PathBuf {
    let p = work.join("s.npy");
    if !p.exists() {
        write(&p, &generate::npy_f32(&[5, 3, 4], |i| (i % 7) as f32));
        write(
            &work.join("s.truth.npy"),
            &generate::npy_f32(&[3, 4], |i| i as f32),
        );
        write(
            &work.join("s.prnu.npy"),
            &generate::npy_f32(&[3, 4], |i| 0.9 + (i % 3) as f32 * 0.1),
        );
        write(
            &work.join("s.dsnu.npy"),
            &generate::npy_f32(&[3, 4], |i| (i % 5) as f32 * 2.0),
        );
        write(
            &work.join("s.wrong-size.npy"),
            &generate::npy_f32(&[4, 3], |_| 1.0),
        );
        write(
            &work.join("s.motion.npy"),
            &generate::npy_f32(&[4, 3, 4, 2], |i| (i % 3) as f32 * 0.5),
        );
    }
    p
}

fn run_sidecar(input: &[u8], work: &Path) -> String {
    let p = stack_files(work);
    let meta = work.join("m.json");
    write(&meta, input);
    // What `calibrate` and `info` read: a sidecar whose gain or read noise
    // is null is accepted.
    let uncalibrated = outcome(stack_file::read_stack_uncalibrated(&p, Some(&meta)), work);
    let loaded = stack_file::read_stack(&p, Some(&meta));
    let loaded_outcome = match loaded {
        Ok(l) => {
            // What evaluate and the oracle do with the truth.
            let _ = l.truth_image();
            let _ = l.warnings();
            let truth =
                pipeline::truth_displacement(&l.stack, l.motion_field.as_ref().map(|f| f.view()));
            format!("ok | {}", outcome(truth, work))
        }
        Err(e) => classify(&e.to_string(), work),
    };
    format!("{uncalibrated} | {loaded_outcome}")
}

fn run_tiff_stack(input: &[u8], work: &Path) -> String {
    let p = work.join("s.tif");
    write(&p, input);
    let meta = work.join("plain.json");
    write(&meta, PLAIN_SIDECAR.as_bytes());
    outcome(stack_file::read_stack(&p, Some(&meta)), work)
}

fn run_frame_folder(input: &[u8], work: &Path) -> String {
    let dir = work.join("frames");
    let _ = std::fs::remove_dir_all(&dir);
    let _ = std::fs::create_dir(&dir);
    for (k, part) in split_parts(input, 3).iter().enumerate() {
        let (kind, bytes) = part.split_first().unwrap_or((&0, &[]));
        let ext = if kind % 2 == 0 { "png" } else { "tif" };
        write(&dir.join(format!("f{k}.{ext}")), bytes);
    }
    let meta = work.join("plain.json");
    write(&meta, PLAIN_SIDECAR.as_bytes());
    outcome(stack_file::read_stack(&dir, Some(&meta)), work)
}

fn run_scene(input: &[u8], work: &Path) -> String {
    let p = work.join("scene.img");
    write(&p, input);
    outcome(multicapture::simulate::load_image(&p), work)
}

fn run_motion_csv(input: &[u8], work: &Path) -> String {
    let p = work.join("path.csv");
    write(&p, input);
    let positions = multicapture::simulate::read_path_csv(&p);
    let spec = multicapture::simulate::MotionSpec::parse(&format!("path:{}", p.display()));
    format!("{} | {}", outcome(positions, work), outcome(spec, work))
}

fn run_image(input: &[u8], work: &Path) -> String {
    let (kind, bytes) = input.split_first().unwrap_or((&0, &[]));
    let ext = ["exr", "tif", "png", "npy"][usize::from(*kind % 4)];
    let p = work.join(format!("img.{ext}"));
    write(&p, bytes);
    outcome(image_file::read_image(&p), work)
}

fn run_cli(input: &[u8], _work: &Path) -> String {
    let text = String::from_utf8_lossy(input);
    let tokens: Vec<&str> = text.split('\0').collect();
    let mut args = vec!["multicapture"];
    args.extend(
        tokens
            .iter()
            .copied()
            .filter(|t| !t.is_empty() || tokens.len() > 1),
    );
    let parsed = match multicapture_cli::parse_args(&args) {
        Ok(_) => "ok".to_string(),
        Err(e) => classify(&e, Path::new("/nonexistent")),
    };
    // The values the commands parse after clap: every token through each
    // value parser (a `path:` motion reads a file: the motion-csv target
    // covers that reader).
    for t in &tokens {
        let _ = multicapture::pipeline::EstimatorKind::parse(t);
        let _ = multicapture::pipeline::MotionMethod::parse(t);
        let _ = multicapture::simulate::Window::parse(t);
        let _ = multicapture::limits::parse_size(t);
        if !t.starts_with("path") {
            let _ = multicapture::simulate::MotionSpec::parse(t);
        }
        if t.starts_with("chart:") {
            let _ = multicapture::simulate::SceneSpec::parse(t);
        }
    }
    parsed
}

/// The sensor numbers of a `reconstruct` input, from its parameter bytes.
/// The pixel maps parameter byte 16 asks for (none, the response, the dark
/// offset or both), from the values after the frames: `rows * cols` for
/// the response, then as many for the offset (a map short of values is
/// left out).
fn small_maps(
    p: &[u8],
    values: &[f32],
    (rows, cols): (usize, usize),
) -> multicapture::Result<multicapture::PixelMaps> {
    let which = p.get(16).copied().unwrap_or(0) % 4;
    let map = |k: usize| {
        let part = values.get(k * rows * cols..(k + 1) * rows * cols)?;
        ndarray::Array2::from_shape_vec((rows, cols), part.to_vec()).ok()
    };
    let response = if which & 1 == 1 { map(0) } else { None };
    let dark_offset_e = if which & 2 == 2 { map(1) } else { None };
    multicapture::PixelMaps::new(response, dark_offset_e)
}

fn small_meta(p: &[u8], captures: usize) -> multicapture::StackMeta {
    use multicapture::{ReadMode, StackMeta, Units};
    let b = |i: usize| p.get(i).copied().unwrap_or(0);
    let scale = |i: usize| -> f64 {
        // From 1e-12 to 1e12 and the edges of the valid ranges.
        match b(i) % 16 {
            0 => 0.0,
            1 => 1e-12,
            2 => 1e12,
            3 => 1e15,
            4 => 1e-9,
            5 => 1e9,
            _ => f64::from(b(i)) * 0.37 + 0.01,
        }
    };
    let mode = if b(0) % 2 == 0 {
        ReadMode::Nondestructive
    } else {
        ReadMode::Destructive
    };
    let mut m = StackMeta::electrons(mode, 0.01, scale(1));
    m.units = if b(2) % 2 == 0 {
        Units::Dv
    } else {
        Units::Electrons
    };
    m.gain_e_per_dv = scale(3).max(1e-9);
    m.adc_bits = (b(4) % 3 == 0).then(|| u32::from(b(5) % 16) + 1);
    m.full_well_e = (b(6) % 3 == 0).then(|| scale(7).max(1.0));
    m.cds_applied = b(8) % 2 == 0;
    m.adc_clips = b(9) % 2 == 0;
    m.dark_current_e_per_s = if b(10) % 4 == 0 { scale(11) } else { 0.0 };
    if b(12) % 2 == 0 {
        m.truth = Some(multicapture::Truth {
            image: String::new(),
            electrons_per_level_per_capture: 7.5,
            motion: multicapture::MotionTruth::Global {
                positions: (0..captures)
                    .map(|k| [(k * usize::from(b(13) % 3)) as f64, (k % 2) as f64])
                    .collect(),
            },
            border_px: (b(14) % 2 == 0).then_some(usize::from(b(15) % 3)),
            gain_e_per_dv: None,
            read_noise_e: None,
            colour: None,
        });
    }
    m
}

fn run_reconstruct(input: &[u8], work: &Path) -> String {
    use pipeline::{EstimatorKind as E, MotionMethod as M, ReconstructOptions};
    let parts = split_parts(input, 2);
    let (params, data) = (&parts[0], &parts[1]);
    let [frames, rows, cols] =
        [0, 1, 2].map(|i| usize::from(data.get(i).copied().unwrap_or(0) % 12));
    let values: Vec<f32> = data
        .get(3..)
        .unwrap_or(&[])
        .chunks_exact(4)
        .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
        .collect();
    let n = frames * rows * cols;
    if n == 0 || values.len() < n {
        return "short".to_string();
    }
    let Ok(array) = ndarray::Array3::from_shape_vec((frames, rows, cols), values[..n].to_vec())
    else {
        return "shape".to_string();
    };
    let meta = small_meta(params, frames.saturating_sub(1));
    let maps = small_maps(params, &values[n..], (rows, cols));
    let stack = match multicapture::CaptureStack::new(array, meta)
        .and_then(|s| maps.and_then(|m| s.with_maps(m)))
    {
        Ok(s) => s,
        Err(e) => return classify(&e.to_string(), work),
    };
    let mut outcomes = Vec::new();
    for (estimator, motion) in [
        (E::First, M::None),
        (E::Last, M::None),
        (E::Liu, M::None),
        (E::Blue, M::None),
        (E::Blue, M::Paper),
        (E::Blue, M::Oracle),
        (E::Blue, M::Auto),
        (E::Paper, M::None),
        (E::Paper, M::Paper),
        (E::Paper, M::Oracle),
    ] {
        let opts = ReconstructOptions { motion, estimator };
        outcomes.push(outcome(
            pipeline::reconstruct(&stack, None, &opts, &NoProgress),
            work,
        ));
    }
    outcomes.join(" | ")
}
