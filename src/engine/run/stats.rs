//! Means and spreads over independent runs.

use serde::{Deserialize, Serialize};

/// One point of a figure: the mean and sample standard deviation over runs.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Point {
    pub x: usize,
    pub mean: f64,
    pub std: f64,
    pub runs: usize,
}

/// One line of a figure.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Series {
    pub method: String,
    pub points: Vec<Point>,
}

impl Series {
    /// Aggregates curves of equal length (one per run) point by point; the
    /// first point is at `first_x`.
    pub fn from_runs(method: &str, first_x: usize, runs: &[Vec<f64>]) -> Series {
        let len = runs.iter().map(Vec::len).min().unwrap_or(0);
        let points = (0..len)
            .map(|i| {
                let values: Vec<f64> = runs.iter().map(|run| run[i]).collect();
                let (mean, std) = mean_and_std(&values);
                Point {
                    x: first_x + i,
                    mean,
                    std,
                    runs: values.len(),
                }
            })
            .collect();
        Series {
            method: method.to_owned(),
            points,
        }
    }

    /// The mean of the point means over the first `count` points.
    pub fn mean_of_first(&self, count: usize) -> f64 {
        let first = &self.points[..count.min(self.points.len())];
        first.iter().map(|p| p.mean).sum::<f64>() / first.len() as f64
    }
}

/// The mean and the sample standard deviation (n - 1; 0 for a single value).
pub fn mean_and_std(values: &[f64]) -> (f64, f64) {
    let n = values.len() as f64;
    let mean = values.iter().sum::<f64>() / n;
    if values.len() < 2 {
        return (mean, 0.0);
    }
    let variance = values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (n - 1.0);
    (mean, variance.sqrt())
}
