//! `--help` of every subcommand explains every flag, with units.

use crate::util::ok;

/// The flags `--help` of `sub` lists, and the whole text.
fn help(sub: &str) -> (Vec<String>, String) {
    let dir = std::env::temp_dir();
    let text = ok(&dir, &[sub, "--help"]).stdout;
    let flags = text
        .lines()
        .map(str::trim_start)
        .filter(|l| l.starts_with("--"))
        .map(|l| l.split([' ', '=']).next().unwrap().to_string())
        .collect();
    (flags, text)
}

/// Every flag line is followed by text explaining it (on the same line or
/// the next non-empty one), not just the flag's name.
fn assert_each_flag_explained(sub: &str, text: &str) {
    let lines: Vec<&str> = text.lines().collect();
    for (i, line) in lines.iter().enumerate() {
        let t = line.trim_start();
        if !t.starts_with("--") && !t.starts_with("-h") {
            continue;
        }
        // Same line: two or more spaces after the flag and its value name.
        let same_line = t.split("  ").filter(|s| !s.trim().is_empty()).count() > 1;
        let next_line = lines
            .get(i + 1)
            .is_some_and(|n| !n.trim().is_empty() && !n.trim_start().starts_with('-'));
        assert!(
            same_line || next_line,
            "{sub} --help: '{t}' has no explanation"
        );
    }
}

#[test]
fn every_subcommand_has_help_with_units() {
    let cases: [(&str, &[&str], &[&str]); 5] = [
        (
            "simulate",
            &[
                "--scene",
                "--window",
                "--border",
                "--motion",
                "--captures",
                "--tau",
                "--photons-per-level",
                "--qe",
                "--read-noise",
                "--dark-current",
                "--full-well",
                "--adc-bits",
                "--adc-gain",
                "--mode",
                "--seed",
                "--out",
            ],
            &[
                "seconds",
                "electrons",
                "pixels",
                "electrons per DV",
                "photons",
            ],
        ),
        (
            "reconstruct",
            &[
                "--meta",
                "--estimator",
                "--motion",
                "--out",
                "--variance",
                "--chi2",
                "--kept",
                "--motion-field",
                "--preview",
            ],
            &[
                "DV",
                "N*tau",
                "first, last",
                "liu",
                "blue",
                "paper",
                "oracle",
            ],
        ),
        (
            "evaluate",
            &["--truth", "--json"],
            &["DV", "paper_std", "psnr_db"],
        ),
        ("info", &["--meta"], &["sidecar", "NAME.npy"]),
        (
            "bench",
            &[
                "--stack",
                "--size",
                "--captures",
                "--scene",
                "--run",
                "--json",
            ],
            &["ROWSxCOLS", "Mpixel-reads", "ESTIMATOR:MOTION"],
        ),
    ];
    for (sub, flags, words) in cases {
        let (listed, text) = help(sub);
        for f in flags {
            assert!(
                listed.iter().any(|l| l == f),
                "{sub} --help lacks {f}:\n{text}"
            );
        }
        for w in words {
            assert!(text.contains(w), "{sub} --help never says '{w}':\n{text}");
        }
        assert_each_flag_explained(sub, &text);
    }
    // The top-level help names the conventions and every subcommand.
    let top = ok(&std::env::temp_dir(), &["--help"]).stdout;
    for w in ["simulate", "reconstruct", "evaluate", "info"] {
        assert!(top.contains(w), "top-level --help lacks {w}:\n{top}");
    }
}
