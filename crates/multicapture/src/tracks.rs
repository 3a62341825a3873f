//! Trajectories of scene points over the sensor and the charge averaged along
//! them (the paper's section II.2, equations 2.2.2-2.2.6; appendix `convert`
//! and `qModifier`), faithful to the original code.
//!
//! # Tracks
//!
//! A [`Track`] follows the scene point seen at one pixel during the first
//! capture. It is the original's `motion{i,j}` matrix: a list of
//! [`TrackPoint`]s `(row, col, frame)` where the point sits at pixel
//! `(row, col)` from read `frame` on (0-based indices into the cumulative stack
//! `Q`, frame 0 = reset; the original's 1-based `[i j f]` is
//! `[row + 1, col + 1, frame + 1]`). The first point is `(r, c, 0)`, the last
//! a closing point at frame `N` (the last read). [`convert`] builds them from a
//! motion field like the original:
//!
//! - for each interval `t = 0..N-1` it reads the vector at the point's current
//!   position, `field[t, current]`, although the field stores the vector at the
//!   position *after* the move (the original does the same; for a global
//!   motion the two agree except at the patch's edge);
//! - a non-zero vector `v` appends `(current + v, t + 2)` (the original's
//!   `[p + v, time + 2]` with 1-based `time = t + 1`);
//! - finally a closing point `(last position, N)` is appended unless the last
//!   point is already at frame `N` (a move in the last interval: then that
//!   move's point itself closes the track, as in the original).
//!
//! Vectors are rounded to whole pixels (the paper's fields are whole pixels;
//! sub-pixel tracks are for other estimators).
//!
//! **Leaving the sensor.** The original would index out of range (an Octave
//! error) when `current + v` lies outside the sensor. The reference runs never
//! do: the paper's block matcher leaves a border of `hbs + sr >= sr` pixels at
//! zero, so a track can reach but never cross the outermost rows, and
//! `realMVF` with offset 16 keeps all vectors 16 pixels inside. We *stop* such
//! a track: it is closed at the point it had, with the closing frame `t + 1`
//! (the last read taken while the point was still on that pixel), and no later
//! vector is read. Its last segment then ends early and the estimator uses
//! fewer reads for it.
//!
//! # Averaging (`qModifier`)
//!
//! [`q_modifier`] turns each track into per-pixel averaged cumulative charges
//! (`modQ`, the `Q~_j` of 2.2.6) and their counts (`num`, the `n_j`). Segment
//! `k` of a track, at pixel `p_k` from frame `f_k` to the next point's frame
//! `f_{k+1}`, contributes `Q[f_k + j](p_k) - Q[f_k](p_k)` to
//! `modQ[j](start pixel)` and 1 to `num[j]` for `j = 1, 2, ...`, using reads
//! `f_k + 1 ..= f_{k+1} - 1`, and for the last segment `..= f_{k+1}`. So at
//! each move the read `f_{k+1}` is used by no segment: **the capture during
//! which the move was detected is dropped** (the first capture at the new
//! pixel; the new segment takes it as its origin). Under the reference runs'
//! 4-pixel diagonal motion (moves in intervals 1, 5, 9, 13, 0-based) a pixel
//! whose track follows all four moves uses 12 of the 16 captures (segments of
//! 2, 3, 3, 3 and 1 captures: 2 + 3 + 3 + 3 + 1 = 12; captures 3, 7, 11 and
//! 15, 1-based, the first ones at each new position, are lost). On the
//! cameraman reference (test `captures_dropped_by_the_oracle_tracks`), the
//! oracle tracks use 12 captures at 4761 pixels (the 69 x 69 rectangle of
//! `realMVF`), 13, 14 or 15 at 137 pixels each (edge pixels that leave that
//! rectangle and stop following), 16 at the 4828 others (the black frame,
//! which never moves); the estimated (`mvf_paper`) tracks use 12 at 1514
//! pixels, 13 at 626, 14 at 593, 15 at 583 and 16 at 6684: most moves are
//! missed (see [`crate::motion::blockmatch`]), which costs blur, not captures.
//! Finally `modQ[j]` is divided by `num[j]` where `num[j] > 0`. `modQ[0]` and
//! `num[0]` are 0.

use ndarray::{Array3, ArrayView3, Axis};
use rayon::prelude::*;

use crate::error::{Error, Result};
use crate::motion::MotionField;

/// One row of a track: the scene point is at pixel `(row, col)` from read
/// `frame` on (0-based; see the module docs).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct TrackPoint {
    /// Sensor row, 0-based.
    pub row: usize,
    /// Sensor column, 0-based.
    pub col: usize,
    /// Index into the cumulative stack `Q` (0 = reset read) of the segment's
    /// origin read.
    pub frame: usize,
}

/// The trajectory of the scene point seen at one pixel during the first
/// capture: the original's `motion{i,j}` (see the module docs). `points[0]` is
/// the start pixel at frame 0, the last point closes the track.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Track {
    /// The rows, in time order; at least 2 for a valid track.
    pub points: Vec<TrackPoint>,
}

impl Track {
    /// The pixel of the first capture this track belongs to.
    pub fn start(&self) -> Option<(usize, usize)> {
        self.points.first().map(|p| (p.row, p.col))
    }
}

/// The original's `convert`: one track per pixel, in row-major pixel order
/// (`tracks[r * cols + c]` starts at `(r, c)`); see the module docs for the
/// rules, including tracks leaving the sensor.
pub fn convert(field: &MotionField) -> Vec<Track> {
    let (t_count, rows, cols) = (field.intervals(), field.rows(), field.cols());
    let closing = t_count + 1;
    (0..rows * cols)
        .into_par_iter()
        .map(|idx| {
            let (r, c) = (idx / cols, idx % cols);
            let mut points = vec![TrackPoint {
                row: r,
                col: c,
                frame: 0,
            }];
            let (mut pr, mut pc) = (r as i64, c as i64);
            let mut left = false;
            for t in 0..t_count {
                let v = field.get(t, pr as usize, pc as usize);
                let (vr, vc) = (v[0].round() as i64, v[1].round() as i64);
                if vr != 0 || vc != 0 {
                    let (nr, nc) = (pr + vr, pc + vc);
                    if nr < 0 || nc < 0 || nr >= rows as i64 || nc >= cols as i64 {
                        points.push(TrackPoint {
                            row: pr as usize,
                            col: pc as usize,
                            frame: t + 1,
                        });
                        left = true;
                        break;
                    }
                    pr = nr;
                    pc = nc;
                    points.push(TrackPoint {
                        row: nr as usize,
                        col: nc as usize,
                        frame: t + 2,
                    });
                }
            }
            let last = *points.last().expect("a track has a first point");
            if !left && last.frame != closing {
                points.push(TrackPoint {
                    frame: closing,
                    ..last
                });
            }
            Track { points }
        })
        .collect()
}

/// The original's `qModifier`: averaged cumulative charge `modQ` and counts
/// `num` per pixel along the tracks (see the module docs). `q` is the stack
/// `(N + 1, rows, cols)`; the outputs have the same shape.
///
/// Errors: not exactly one track per pixel, a track with fewer than 2 points
/// (the original's own error), points outside the sensor, frames decreasing
/// or past `N`.
pub fn q_modifier(q: ArrayView3<f64>, tracks: &[Track]) -> Result<(Array3<f64>, Array3<f64>)> {
    let (frames, rows, cols) = q.dim();
    if tracks.len() != rows * cols {
        return Err(Error::param(
            "tracks",
            format!(
                "{} tracks for a {rows}x{cols} sensor: need exactly one per pixel",
                tracks.len()
            ),
        ));
    }
    // Index the tracks by start pixel, checking them.
    let mut by_pixel: Vec<Option<&Track>> = vec![None; rows * cols];
    for (k, track) in tracks.iter().enumerate() {
        if track.points.len() < 2 {
            return Err(Error::param(
                "tracks",
                format!(
                    "track {k} has {} points: a track needs at least 2 (start and close)",
                    track.points.len()
                ),
            ));
        }
        let mut prev_frame = 0;
        for (m, p) in track.points.iter().enumerate() {
            if p.row >= rows || p.col >= cols || p.frame >= frames || p.frame < prev_frame {
                return Err(Error::param(
                    "tracks",
                    format!(
                        "track {k} point {m} = {p:?}: must lie in the {rows}x{cols} sensor with frames non-decreasing and < {frames}"
                    ),
                ));
            }
            prev_frame = p.frame;
        }
        let (r, c) = (track.points[0].row, track.points[0].col);
        if by_pixel[r * cols + c].replace(track).is_some() {
            return Err(Error::param(
                "tracks",
                format!("two tracks start at pixel ({r}, {c}): need exactly one per pixel"),
            ));
        }
    }
    // Work in (row, col, frame) layout so that rows are independent, then
    // permute to (frame, row, col).
    let mut modq = Array3::<f64>::zeros((rows, cols, frames));
    let mut num = Array3::<f64>::zeros((rows, cols, frames));
    modq.axis_iter_mut(Axis(0))
        .into_par_iter()
        .zip(num.axis_iter_mut(Axis(0)).into_par_iter())
        .enumerate()
        .for_each(|(r, (mut mq_row, mut n_row))| {
            for c in 0..cols {
                let track = by_pixel[r * cols + c].expect("one track per pixel was checked");
                let mut mq = mq_row.index_axis_mut(Axis(0), c);
                let mut n = n_row.index_axis_mut(Axis(0), c);
                let segments = track.points.len() - 1;
                for k in 0..segments {
                    let p = track.points[k];
                    let origin = p.frame;
                    let mut end = track.points[k + 1].frame; // exclusive
                    if k == segments - 1 {
                        end += 1;
                    }
                    let origin_charge = q[[origin, p.row, p.col]];
                    for f in origin + 1..end {
                        mq[f - origin] += q[[f, p.row, p.col]] - origin_charge;
                        n[f - origin] += 1.0;
                    }
                }
                for j in 0..frames {
                    if n[j] != 0.0 {
                        mq[j] /= n[j];
                    }
                }
            }
        });
    let modq = modq
        .permuted_axes([2, 0, 1])
        .as_standard_layout()
        .into_owned();
    let num = num
        .permuted_axes([2, 0, 1])
        .as_standard_layout()
        .into_owned();
    Ok((modq, num))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::motion::{blockmatch, differential_images, oracle, reference};
    use crate::progress::NoProgress;

    /// Our tracks in the reference files' form: keyed by 1-based (i, j),
    /// rows 1-based.
    fn as_reference(tracks: &[Track]) -> Vec<reference::RefTrack> {
        let mut out: Vec<_> = tracks
            .iter()
            .map(|t| {
                let (r, c) = t.start().unwrap();
                let rows = t
                    .points
                    .iter()
                    .map(|p| [p.row + 1, p.col + 1, p.frame + 1])
                    .collect();
                ((r + 1, c + 1), rows)
            })
            .collect();
        // Column-major pixel order, as the files list them.
        out.sort_by_key(|((i, j), _)| (*j, *i));
        out
    }

    fn fields(dir: &std::path::Path) -> [(&'static str, MotionField); 2] {
        let q = reference::a3(dir, "Q.npy");
        let dq = differential_images(q.view());
        let lambda = blockmatch::paper_lambda(60.0, 1);
        let paper = blockmatch::paper_block_match(dq.view(), 1, 1, lambda, &NoProgress).unwrap();
        let off = reference::param(dir, "off") as usize;
        let orc = oracle::real_mvf(off, off, &reference::positions(dir), 100, 100).unwrap();
        [("paper", paper), ("oracle", orc)]
    }

    #[test]
    #[ignore = "needs ../shared/reference"]
    fn tracks_and_averages_match_reference_exactly() {
        for name in reference::FOLDERS {
            let dir = reference::folder(name);
            let q = reference::a3(&dir, "Q.npy");
            for (kind, field) in fields(&dir) {
                let tracks = convert(&field);
                let want = reference::tracks(&dir, &format!("tracks_{kind}.txt"));
                let got = as_reference(&tracks);
                assert_eq!(got.len(), want.len());
                let bad = got.iter().zip(&want).filter(|(a, b)| a != b).count();
                assert_eq!(bad, 0, "{name} {kind}: {bad} tracks differ");
                let (modq, num) = q_modifier(q.view(), &tracks).unwrap();
                assert_eq!(
                    modq,
                    reference::a3(&dir, &format!("modq_{kind}.npy")),
                    "{name} {kind} modq"
                );
                assert_eq!(
                    num,
                    reference::a3(&dir, &format!("num_{kind}.npy")),
                    "{name} {kind} num"
                );
            }
        }
    }

    #[test]
    #[ignore = "needs ../shared/reference"]
    fn captures_dropped_by_the_oracle_tracks() {
        let dir = reference::folder("cameraman_seed1");
        let [_, (_, orc)] = fields(&dir);
        let tracks = convert(&orc);
        let q = reference::a3(&dir, "Q.npy");
        let (_, num) = q_modifier(q.view(), &tracks).unwrap();
        // A pixel in the patch centre follows all 4 moves: 5 segments.
        let centre = &tracks[50 * 100 + 50];
        assert_eq!(centre.points.len(), 6);
        // Segment lengths sum to 12 of 16 captures: modQ has entries 1..=3
        // (the longest segment has 3 reads).
        let lens: Vec<usize> = centre
            .points
            .windows(2)
            .enumerate()
            .map(|(k, w)| w[1].frame - w[0].frame - usize::from(k < 4))
            .collect();
        assert_eq!(lens, vec![2, 3, 3, 3, 1]);
        let used: f64 = (0..17).map(|j| num[[j, 50, 50]]).sum();
        assert_eq!(used, 12.0);
        // The histogram of captures used over all pixels, oracle and paper.
        let [(_, paper), _] = fields(&dir);
        for (kind, tracks) in [("oracle", tracks), ("paper", convert(&paper))] {
            let (_, num) = q_modifier(q.view(), &tracks).unwrap();
            let mut hist = std::collections::BTreeMap::new();
            for r in 0..100 {
                for c in 0..100 {
                    let used: f64 = (0..17).map(|j| num[[j, r, c]]).sum();
                    *hist.entry(used as usize).or_insert(0usize) += 1;
                }
            }
            eprintln!("{kind} tracks, captures used per pixel: {hist:?}");
            if kind == "oracle" {
                // 4761 = 69 x 69 pixels follow all 4 moves and use 12.
                assert_eq!(hist[&12], 4761);
            }
        }
    }

    #[test]
    fn convert_follows_moves_and_closes() {
        // 3 captures -> 2 intervals, 5x5 sensor.
        let mut f = MotionField::zeros(2, 5, 5);
        f.set(0, 2, 2, [1.0, 0.0]); // read at the point's own position
        f.set(1, 3, 2, [0.0, 1.0]); // last interval: no closing row
        let tracks = convert(&f);
        let t = &tracks[2 * 5 + 2];
        let pts: Vec<_> = t.points.iter().map(|p| (p.row, p.col, p.frame)).collect();
        assert_eq!(pts, vec![(2, 2, 0), (3, 2, 2), (3, 3, 3)]);
        let still = &tracks[0];
        let pts: Vec<_> = still
            .points
            .iter()
            .map(|p| (p.row, p.col, p.frame))
            .collect();
        assert_eq!(pts, vec![(0, 0, 0), (0, 0, 3)]);
    }

    #[test]
    fn a_track_leaving_the_sensor_stops() {
        let mut f = MotionField::zeros(3, 4, 4);
        f.set(1, 0, 0, [-1.0, 0.0]);
        let tracks = convert(&f);
        let pts: Vec<_> = tracks[0]
            .points
            .iter()
            .map(|p| (p.row, p.col, p.frame))
            .collect();
        // Closed at frame t + 1 = 2: reads 1 and 2 are used.
        assert_eq!(pts, vec![(0, 0, 0), (0, 0, 2)]);
        let q = Array3::from_shape_fn((5, 4, 4), |(k, _, _)| k as f64);
        let (modq, num) = q_modifier(q.view(), &tracks).unwrap();
        assert_eq!(
            (0..5).map(|j| num[[j, 0, 0]]).collect::<Vec<_>>(),
            vec![0.0, 1.0, 1.0, 0.0, 0.0]
        );
        assert_eq!(modq[[2, 0, 0]], 2.0);
    }

    #[test]
    fn q_modifier_drops_the_move_capture_and_averages() {
        // One pixel track: (0,0) from 0, moves to (0,1) at frame 2, closes at 3.
        let tracks_for = |second: Track| {
            vec![
                Track {
                    points: vec![
                        TrackPoint {
                            row: 0,
                            col: 0,
                            frame: 0,
                        },
                        TrackPoint {
                            row: 0,
                            col: 1,
                            frame: 2,
                        },
                        TrackPoint {
                            row: 0,
                            col: 1,
                            frame: 3,
                        },
                    ],
                },
                second,
            ]
        };
        let still = Track {
            points: vec![
                TrackPoint {
                    row: 0,
                    col: 1,
                    frame: 0,
                },
                TrackPoint {
                    row: 0,
                    col: 1,
                    frame: 3,
                },
            ],
        };
        // Q at (0,0): 0, 10, 20, 30; at (0,1): 0, 1, 5, 12.
        let mut q = Array3::<f64>::zeros((4, 1, 2));
        for (k, (a, b)) in [(0.0, 0.0), (10.0, 1.0), (20.0, 5.0), (30.0, 12.0)]
            .into_iter()
            .enumerate()
        {
            q[[k, 0, 0]] = a;
            q[[k, 0, 1]] = b;
        }
        let (modq, num) = q_modifier(q.view(), &tracks_for(still.clone())).unwrap();
        // Segment 1 at (0,0): read 1 only (read 2 is the move's) -> 10.
        // Segment 2 at (0,1) from origin 2: read 3 -> 12 - 5 = 7.
        // modQ[1] = (10 + 7) / 2.
        assert_eq!(num[[1, 0, 0]], 2.0);
        assert_eq!(modq[[1, 0, 0]], 8.5);
        assert_eq!(num[[2, 0, 0]], 0.0);
        assert_eq!(modq[[3, 0, 1]], 12.0);
        // Bad input is an error, not a panic.
        let short = Track {
            points: vec![TrackPoint {
                row: 0,
                col: 1,
                frame: 0,
            }],
        };
        assert!(q_modifier(q.view(), &tracks_for(short)).is_err());
        let dup = tracks_for(still.clone())[0].clone();
        assert!(q_modifier(q.view(), &tracks_for(dup)).is_err());
        let outside = Track {
            points: vec![
                TrackPoint {
                    row: 0,
                    col: 1,
                    frame: 0,
                },
                TrackPoint {
                    row: 0,
                    col: 1,
                    frame: 4,
                },
            ],
        };
        assert!(q_modifier(q.view(), &tracks_for(outside)).is_err());
        assert!(q_modifier(q.view(), &[still]).is_err());
    }
}
