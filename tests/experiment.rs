//! The experiments through the library on the reduced `--quick` protocol, and
//! the `experiment` command through the binary.

use std::process::Command;

use action_priors::engine::experiment::{self, Figure, FigureData, Settings};
use action_priors::engine::learner::Exploration;
use action_priors::engine::run;

fn quick(figure: Figure, threads: usize) -> FigureData {
    quick_with(figure, threads, Exploration::Paper)
}

fn quick_with(figure: Figure, threads: usize, exploration: Exploration) -> FigureData {
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .unwrap();
    let settings = Settings {
        quick: true,
        exploration,
        ..Settings::default()
    };
    experiment::run_figure(figure, &settings, &pool, &run::SolvedTasks::new(), &|| ()).unwrap()
}

#[test]
fn guarded_exploration_is_deterministic_and_leaves_the_uniform_arm_as_the_papers() {
    let paper = quick(Figure::Fig2, 2);
    for exploration in [
        Exploration::GUARDED,
        Exploration::WATCHFUL,
        Exploration::WARY,
        Exploration::SHAPED,
        Exploration::WARY_SHAPED,
        Exploration::WARY_BACKED_SHAPED,
    ] {
        let guarded = quick_with(Figure::Fig2, 1, exploration);
        assert_eq!(
            guarded,
            quick_with(Figure::Fig2, 2, exploration),
            "{exploration}"
        );
        assert_eq!(
            paper.series("uniform"),
            guarded.series("uniform"),
            "{exploration}"
        );
        assert_ne!(
            paper.series("learned"),
            guarded.series("learned"),
            "{exploration}"
        );
    }
}

/// Asserts that method `better` of `with` has a higher early mean (the
/// first 10% of episodes) than method `worse` of `than`, by more than two
/// standard errors of the difference, from the runs' own spread (the mean
/// per-episode standard deviation).
fn assert_higher_early((with, better): (&FigureData, &str), (than, worse): (&FigureData, &str)) {
    let early = with.protocol.episodes / 10;
    let (b, w) = (with.series(better).unwrap(), than.series(worse).unwrap());
    let spread =
        |s: &run::Series| s.points[..early].iter().map(|p| p.std).sum::<f64>() / early as f64;
    let margin = 2.0 * ((spread(b).powi(2) + spread(w).powi(2)) / with.protocol.runs as f64).sqrt();
    let gain = b.mean_of_first(early) - w.mean_of_first(early);
    assert!(
        gain > margin,
        "{better} - {worse} = {gain:.0}, margin {margin:.0}"
    );
}

#[test]
fn the_lapse_makes_the_incorrect_prior_of_fig2_less_costly_early() {
    let paper = quick(Figure::Fig2, 2);
    let watchful = quick_with(Figure::Fig2, 2, Exploration::WATCHFUL);
    assert_higher_early((&watchful, "incorrect"), (&paper, "incorrect"));
}

#[test]
fn boltzmann_exploration_weighs_the_uniform_arm_too_and_its_learned_prior_beats_it_early() {
    let paper = quick(Figure::Fig2, 2);
    let boltzmann = quick_with(Figure::Fig2, 2, Exploration::BOLTZMANN);
    assert_eq!(
        boltzmann,
        quick_with(Figure::Fig2, 1, Exploration::BOLTZMANN)
    );
    assert_ne!(paper.series("uniform"), boltzmann.series("uniform"));
    assert_higher_early((&boltzmann, "learned"), (&boltzmann, "uniform"));
}

#[test]
fn the_same_seed_gives_identical_curves_whatever_the_threads() {
    let one = quick(Figure::Fig3, 1);
    let two = quick(Figure::Fig3, 2);
    assert_eq!(one, two);
}

#[test]
fn the_demonstrations_experiment_learns_with_each_prior_the_same_whatever_the_threads() {
    let data = quick(Figure::Demos, 2);
    let methods: Vec<&str> = data.series.iter().map(|s| s.method.as_str()).collect();
    assert_eq!(methods, Figure::Demos.methods());
    for series in &data.series {
        assert_eq!(
            series.points.len(),
            data.protocol.episodes,
            "{}",
            series.method
        );
        assert_eq!(series.points[0].runs, data.protocol.runs);
    }
    assert_eq!(data.protocol.prior_tasks, 40);
    assert_ne!(data.series("demos0"), data.series("policies"));
    assert_eq!(data, quick(Figure::Demos, 1));
}

#[test]
fn a_learned_prior_beats_uniform_exploration_early_in_fig2() {
    let data = quick(Figure::Fig2, 2);
    assert_higher_early((&data, "learned"), (&data, "uniform"));
}

#[test]
fn the_lifelong_figures_have_a_point_per_prior_task_and_an_optimal_line() {
    let data = quick(Figure::Fig4, 2);
    let tasks = data.protocol.prior_tasks;
    for method in ["uniform", "prior", "optimal"] {
        let series = data.series(method).unwrap();
        let xs: Vec<usize> = series.points.iter().map(|p| p.x).collect();
        assert_eq!(xs, (0..=tasks).collect::<Vec<_>>(), "{method}");
    }
    let optimal = data.series("optimal").unwrap();
    let uniform = data.series("uniform").unwrap();
    assert!(
        optimal
            .points
            .iter()
            .zip(&uniform.points)
            .all(|(o, u)| o.mean > u.mean)
    );
}

fn binary() -> Command {
    Command::new(env!("CARGO_BIN_EXE_action-priors"))
}

#[test]
fn the_command_writes_csv_svg_and_png_and_reports_its_speed() {
    let out = tempfile::tempdir().unwrap();
    let output = binary()
        .args(["experiment", "fig3", "--quick", "--threads", "2", "--out"])
        .arg(out.path())
        .output()
        .unwrap();
    assert!(
        output.status.success(),
        "{}",
        String::from_utf8_lossy(&output.stderr)
    );
    let csv = std::fs::read_to_string(out.path().join("fig3.csv")).unwrap();
    let mut lines = csv.lines();
    assert_eq!(lines.next(), Some("method,x,mean,std,runs"));
    let methods: std::collections::BTreeSet<&str> =
        lines.map(|l| l.split(',').next().unwrap()).collect();
    assert_eq!(
        methods,
        ["optimal", "prior", "uniform"].into_iter().collect()
    );
    let svg = std::fs::read_to_string(out.path().join("fig3.svg")).unwrap();
    assert!(svg.starts_with("<svg") && svg.contains("prior tasks"));
    let png = std::fs::read(out.path().join("fig3.png")).unwrap();
    assert_eq!(&png[..8], b"\x89PNG\r\n\x1a\n");
    let stderr = String::from_utf8(output.stderr).unwrap();
    let last = stderr.lines().last().unwrap();
    let fields: Vec<&str> = last
        .split(' ')
        .map(|f| f.split('=').next().unwrap())
        .collect();
    assert_eq!(fields, ["steps", "seconds", "steps_per_s"], "{last}");
}

#[test]
fn bad_arguments_get_a_one_line_error_exit_code_2_and_write_nothing() {
    let cases: [&[&str]; 7] = [
        &["fig5"],
        &["fig2", "--runs", "0"],
        &["fig2", "--task-size", "10"],
        &["fig3", "--task-size", "0"],
        &["fig3", "--pseudocount", "1e-4"],
        &["fig2", "--pseudocount", "1e7"],
        &["fig2", "--exploration", "shaped:2+boltzmann"],
    ];
    for args in cases {
        let parent = tempfile::tempdir().unwrap();
        let out = parent.path().join("out");
        let output = binary()
            .arg("experiment")
            .args(args)
            .arg("--out")
            .arg(&out)
            .output()
            .unwrap();
        let stderr = String::from_utf8(output.stderr).unwrap();
        assert_eq!(output.status.code(), Some(2), "{args:?}: {stderr}");
        assert_eq!(stderr.lines().count(), 1, "{args:?}: {stderr}");
        assert!(!out.exists(), "{args:?} wrote {}", out.display());
    }
}

#[test]
fn the_features_experiment_learns_with_the_features_the_rule_keeps() {
    let data = quick(Figure::Features, 2);
    assert_eq!(data, quick(Figure::Features, 1));
    let selection = data.selection.as_ref().unwrap();
    let analysis = &selection.analysis;
    assert_eq!(selection.names.len(), analysis.features.len());
    let deltas: Vec<f64> = analysis.features.iter().map(|f| f.delta).collect();
    let mean = deltas.iter().sum::<f64>() / deltas.len() as f64;
    assert!((analysis.threshold - mean).abs() < 1e-12);
    for f in &analysis.features {
        assert_eq!(f.kept, f.delta >= analysis.threshold - 1e-12, "{f:?}");
    }
    assert!(!analysis.kept().is_empty());
    for method in ["uniform", "phi3", "selected", "rich"] {
        let series = data.series(method).unwrap();
        assert_eq!(series.points.len(), data.protocol.episodes, "{method}");
    }
}
