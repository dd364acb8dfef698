//! Observation features chosen by prior entropy, beyond the paper (its
//! journal version): priors over the rich candidate features
//! ([`KeyScheme::Rich`]) from Figure 6's training tasks, the features the
//! rule keeps (delta at least the mean delta), and Figure 6's learning with
//! the kept subset against phi3 and the full rich set.

use super::figures::{Context, curves_by_method, modified_run, modified_training};
use super::{FigureData, Selection};
use crate::engine::domain::{KeyScheme, RICH_FEATURES, RichFeatures};
use crate::engine::prior::{Key, analyze_features};
use crate::engine::run::{PriorChoice, Snapshot};

pub(super) fn features(cx: &Context) -> FigureData {
    let mut priors = cx.learned_priors(&modified_training(cx), &[KeyScheme::Rich, KeyScheme::Phi3]);
    let phi3 = priors.pop().expect("one prior per scheme").into_table();
    let rich = priors.pop().expect("one prior per scheme").into_table();
    let analysis = analyze_features(&rich, RICH_FEATURES.len(), None)
        .expect("training policies count at every rich key they visit");
    // The largest delta reaches the mean, so the rule keeps a feature.
    let kept = RichFeatures::new(analysis.kept()).expect("the rule keeps a feature");
    let selected = rich.pooled(|key| {
        let values = key.values().iter().enumerate();
        Some(Key(values
            .filter(|&(i, _)| kept.contains(i))
            .map(|(_, &v)| v)
            .collect()))
    });
    let arms = [
        (KeyScheme::Phi3, &phi3),
        (KeyScheme::RichSubset(kept), &selected),
        (KeyScheme::Rich, &rich),
    ];
    let mut data = curves_by_method(cx, |run, method| match method {
        0 => modified_run(cx, run, PriorChoice::Uniform, None),
        m => {
            let (scheme, table) = arms[m - 1];
            modified_run(
                cx,
                run,
                PriorChoice::Stored { scheme },
                Some(Snapshot::Table(table)),
            )
        }
    });
    data.selection = Some(Selection {
        names: RICH_FEATURES.to_vec(),
        analysis,
    });
    data
}
