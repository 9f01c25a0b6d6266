//! `sar bench mission`: mission effectiveness per router (see `sar_sim::effectiveness`):
//! the paper's Table 4 case first, then the spread over generated scenarios.

use indicatif::{ProgressBar, ProgressStyle};
use sar_interfaces::config::RouterKind;
use sar_interfaces::scenario::Scenario;
use sar_sim::effectiveness::{MissionOutcome, ScenarioResult, evaluate, generated};
use serde::Serialize;

/// `--routers lig,insertion`.
pub fn parse_routers(list: &str) -> anyhow::Result<Vec<RouterKind>> {
    list.split(',')
        .map(|r| match r.trim() {
            "nn" => Ok(RouterKind::Nn),
            "lig" => Ok(RouterKind::Lig),
            "insertion" | "ours" => Ok(RouterKind::Insertion),
            other => anyhow::bail!("--routers: `{other}` is no router (use nn, lig, insertion)"),
        })
        .collect()
}

/// One router over the generated scenarios.
#[derive(Debug, Serialize)]
struct Spread {
    router: String,
    scenarios: usize,
    victims: usize,
    seeable: usize,
    found: usize,
    visited: usize,
    ghosts: usize,
    /// Missions a failsafe action ended early.
    failsafe_ended: usize,
    localisation_mean_m: f64,
    localisation_max_m: f64,
    mission_mean_s: f64,
    wait_mean_s: f64,
    wait_max_s: f64,
    to_oracle_mean: f64,
    to_oracle_max: f64,
    to_bound_mean: f64,
}

fn spread(results: &[ScenarioResult], k: usize) -> Spread {
    let runs: Vec<&MissionOutcome> = results.iter().map(|r| &r.runs[k]).collect();
    let sum = |f: fn(&MissionOutcome) -> usize| runs.iter().map(|r| f(r)).sum::<usize>();
    let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len().max(1) as f64;
    let max = |v: &[f64]| v.iter().copied().fold(0.0, f64::max);
    let to_oracle: Vec<f64> = results.iter().map(|r| r.ratios(k).0).collect();
    let to_bound: Vec<f64> = results.iter().map(|r| r.ratios(k).1).collect();
    let loc_mean: Vec<f64> = runs.iter().filter_map(|r| r.localisation_mean_m).collect();
    let loc_max: Vec<f64> = runs.iter().filter_map(|r| r.localisation_max_m).collect();
    let wait_mean: Vec<f64> = runs.iter().filter_map(|r| r.wait_mean_s).collect();
    let wait_max: Vec<f64> = runs.iter().filter_map(|r| r.wait_max_s).collect();
    Spread {
        router: runs[0].router.clone(),
        scenarios: runs.len(),
        victims: sum(|r| r.victims),
        seeable: sum(|r| r.seeable),
        found: sum(|r| r.found),
        visited: sum(|r| r.visited),
        ghosts: sum(|r| r.ghosts),
        failsafe_ended: sum(|r| usize::from(r.failsafe.is_some())),
        localisation_mean_m: mean(&loc_mean),
        localisation_max_m: max(&loc_max),
        mission_mean_s: mean(&runs.iter().map(|r| r.mission_s).collect::<Vec<_>>()),
        wait_mean_s: mean(&wait_mean),
        wait_max_s: max(&wait_max),
        to_oracle_mean: mean(&to_oracle),
        to_oracle_max: max(&to_oracle),
        to_bound_mean: mean(&to_bound),
    }
}

fn opt(v: Option<f64>, digits: usize) -> String {
    v.map(|x| format!("{x:.digits$}")).unwrap_or_else(|| "-".into())
}

fn print_case(r: &ScenarioResult) {
    println!(
        "{:<8} {:>12} {:>8} {:>6} {:>16} {:>10} {:>16} {:>9} {:>8}",
        "router",
        "found/seen",
        "visited",
        "ghost",
        "loc. err mean/max",
        "mission",
        "wait mean/max",
        "/oracle",
        "/bound"
    );
    let rows = (0..r.runs.len()).flat_map(|k| {
        let (to_oracle, to_bound) = r.ratios(k);
        let oracle = &r.oracles[k];
        [
            (&r.runs[k], r.runs[k].router.clone(), to_oracle, to_bound),
            (
                oracle,
                format!("{}*", oracle.router),
                1.0,
                oracle.mission_s / r.omniscient_bound_s,
            ),
        ]
    });
    for (run, name, to_oracle, to_bound) in rows {
        println!(
            "{:<8} {:>5}/{:<2}({:>2}) {:>8} {:>6} {:>8}/{:<5} m {:>8.0} s {:>7}/{:<5} s {:>9.4} {:>8.2}",
            name,
            run.found,
            run.seeable,
            run.victims,
            run.visited,
            run.ghosts,
            opt(run.localisation_mean_m, 2),
            opt(run.localisation_max_m, 2),
            run.mission_s,
            opt(run.wait_mean_s, 0),
            opt(run.wait_max_s, 0),
            to_oracle,
            to_bound
        );
    }
    for (run, name) in r
        .runs
        .iter()
        .map(|x| (x, x.router.clone()))
        .chain(r.oracles.iter().map(|x| (x, format!("{}*", x.router))))
    {
        if let Some(f) = &run.failsafe {
            println!("{name}: ended by the failsafe: {f}");
        }
    }
    println!(
        "* the oracle: the same sweep and router, every victim known exactly once in the camera's footprint; \
         omniscient bound {:.0} s (home, every victim, home, at cruise speed)",
        r.omniscient_bound_s
    );
}

pub fn run(runs: usize, routers: &[RouterKind], json: bool) -> anyhow::Result<()> {
    anyhow::ensure!(!routers.is_empty(), "--routers: name at least one");
    let mut paper = Scenario::paper_default();
    paper.name = "paper Table 4: 25 victims, 600 m x 400 m, 5 m/s".into();
    let bar = if json {
        ProgressBar::hidden()
    } else {
        ProgressBar::new(runs as u64 + 1)
    };
    bar.set_style(
        ProgressStyle::with_template("{msg:<48} [{bar:30}] {pos}/{len} scenarios, {elapsed}")
            .expect("a valid template")
            .progress_chars("=> "),
    );
    bar.set_message("the paper's case");
    let paper_result = evaluate(&paper, routers);
    bar.inc(1);
    let mut results = Vec::with_capacity(runs);
    for k in 0..runs as u64 {
        let s = generated(k);
        bar.set_message(s.name.clone());
        results.push(evaluate(&s, routers));
        bar.inc(1);
    }
    bar.finish_and_clear();
    let spreads: Vec<Spread> = (0..routers.len()).map(|k| spread(&results, k)).collect();
    if json {
        println!(
            "{}",
            serde_json::json!({ "paper": paper_result, "scenarios": results, "spread": spreads })
        );
        return Ok(());
    }
    println!("{}", paper_result.scenario);
    print_case(&paper_result);
    if runs > 0 {
        println!(
            "\nSpread over {runs} generated scenarios (10-50 victims, rectangles and L-shapes, 200-500 m x 300-700 m):"
        );
        println!(
            "{:<8} {:>16} {:>8} {:>6} {:>9} {:>16} {:>10} {:>16} {:>17} {:>8}",
            "router",
            "found/seen(all)",
            "visited",
            "ghost",
            "failsafe",
            "loc. err mean/max",
            "mission",
            "wait mean/max",
            "/oracle mean/max",
            "/bound"
        );
        for s in &spreads {
            println!(
                "{:<8} {:>6}/{:<4}({:>4}) {:>8} {:>6} {:>9} {:>8.2}/{:<5.2} m {:>8.0} s {:>7.0}/{:<5.0} s {:>8.4}/{:<8.4} {:>8.2}",
                s.router,
                s.found,
                s.seeable,
                s.victims,
                s.visited,
                s.ghosts,
                s.failsafe_ended,
                s.localisation_mean_m,
                s.localisation_max_m,
                s.mission_mean_s,
                s.wait_mean_s,
                s.wait_max_s,
                s.to_oracle_mean,
                s.to_oracle_max,
                s.to_bound_mean
            );
        }
    }
    Ok(())
}
