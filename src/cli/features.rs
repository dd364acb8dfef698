//! `action-priors features`: a domain's observation features scored by the
//! entropy of its priors (AnalyzeFeatures).

use super::{CliError, ServerArg, print_stdout};
use crate::service::grpc::proto::domains_client::DomainsClient;
use crate::service::grpc::proto::{AnalyzeFeaturesRequest, AnalyzeFeaturesResponse};

#[derive(Debug, clap::Args)]
pub struct FeaturesArgs {
    /// The domain to analyse (observation-keyed, with feature names).
    #[arg(long, env = "ACTION_PRIORS_DOMAIN")]
    pub domain: String,
    /// Keep a feature when its delta reaches this many nats [default: the
    /// mean delta].
    #[arg(long)]
    pub threshold: Option<f64>,
    /// Print the analysis as JSON instead of a table.
    #[arg(long)]
    pub json: bool,
    #[command(flatten)]
    pub server: ServerArg,
}

pub async fn run(args: FeaturesArgs) -> Result<(), CliError> {
    let mut domains = DomainsClient::new(args.server.connect().await?);
    let request = AnalyzeFeaturesRequest {
        domain: args.domain.clone(),
        threshold: args.threshold,
    };
    let analysis = domains.analyze_features(request).await?.into_inner();
    if args.json {
        print_stdout(format_args!("{}\n", json(&args.domain, &analysis)))
    } else {
        let table = table(&args.domain, args.threshold.is_some(), &analysis);
        print_stdout(format_args!("{table}"))
    }
}

fn json(domain: &str, analysis: &AnalyzeFeaturesResponse) -> serde_json::Value {
    let features: Vec<_> = analysis
        .features
        .iter()
        .map(|f| {
            serde_json::json!({
                "name": f.name,
                "entropy_without": f.entropy_without,
                "delta": f.delta,
                "kept": f.kept,
            })
        })
        .collect();
    serde_json::json!({
        "domain": domain,
        "version": analysis.version,
        "entropy": analysis.entropy,
        "threshold": analysis.threshold,
        "features": features,
    })
}

fn table(domain: &str, given: bool, analysis: &AnalyzeFeaturesResponse) -> String {
    let source = if given { "given" } else { "the mean delta" };
    let width = analysis
        .features
        .iter()
        .map(|f| f.name.len())
        .chain(["feature".len()])
        .max()
        .unwrap_or_default();
    let mut out = format!(
        "domain {domain} at version {}: entropy {:.6} nats, threshold {:.6} ({source})\n",
        analysis.version, analysis.entropy, analysis.threshold
    );
    out += &format!(
        "{:<width$}  {:>12}  {:>12}  kept\n",
        "feature", "without", "delta"
    );
    for f in &analysis.features {
        let kept = if f.kept { "yes" } else { "no" };
        out += &format!(
            "{:<width$}  {:>12.6}  {:>12.6}  {kept}\n",
            f.name, f.entropy_without, f.delta
        );
    }
    out
}
