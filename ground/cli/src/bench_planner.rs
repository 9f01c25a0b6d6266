//! `sar bench planner`: prints the planner benchmark (see `sar_eval::planner`).

use sar_eval::planner::{self as bench, PAPER};
use std::path::Path;

pub fn run(seeds: u64, json: bool, instance: Option<&Path>) -> anyhow::Result<()> {
    if let Some(path) = instance {
        let text = std::fs::read_to_string(path).map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
        let file: bench::InstanceFile =
            serde_json::from_str(&text).map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
        let routers = bench::run_instance(&file);
        if json {
            println!("{}", serde_json::json!({ "routers": routers }));
        } else {
            for (name, r) in &routers {
                println!(
                    "{name:<10} {:>9.1} m  {:>9.0} us  {:?}",
                    r.length_m, r.replan_us, r.order
                );
            }
        }
        return Ok(());
    }
    let progress = |label: &'static str, total: u64| {
        move |i: u64| {
            if !json && (i + 1).is_multiple_of(25) {
                eprintln!("  {label}: {}/{total}", i + 1);
            }
        }
    };
    eprintln!("static case: {seeds} instances of 25 ROIs ...");
    let static_rows = bench::static_case(seeds, 25, progress("static", seeds));
    let dyn_seeds = seeds.min(30);
    eprintln!("dynamic case: {dyn_seeds} missions ...");
    let dynamic_rows = bench::dynamic_case(dyn_seeds, 25, progress("dynamic", dyn_seeds));
    eprintln!("scaling ...");
    let scaling_rows = bench::scaling(&[25, 100, 1000], 30);
    if json {
        println!(
            "{}",
            serde_json::json!({ "static": static_rows, "dynamic": dynamic_rows, "scaling": scaling_rows,
                "paper": PAPER.iter().map(|(k, name, t, ms)| serde_json::json!({"router": k, "name": name, "time_s": t, "latency_ms": ms})).collect::<Vec<_>>() })
        );
        return Ok(());
    }
    println!(
        "\nTable 4 side by side: {seeds} instances, 25 ROIs uniform in 600 m x 400 m, open path from home, 5 m/s"
    );
    println!(
        "{:<10} {:>10} {:>12} {:>12} {:>13} {:>12}   paper: time, latency",
        "router", "time (s)", "ratio (mean)", "ratio (max)", "replan mean", "replan p99"
    );
    for r in &static_rows {
        let paper = PAPER
            .iter()
            .find(|p| p.0 == r.router)
            .map(|p| format!("{:.0} s, {} ms ({})", p.2, p.3, p.1));
        println!(
            "{:<10} {:>10.1} {:>12.4} {:>12.4} {:>10.0} us {:>9.0} us   {}",
            r.router,
            r.mean_time_s,
            r.mean_ratio_to_reference,
            r.worst_ratio_to_reference,
            r.replan_mean_us,
            r.replan_p99_us,
            paper.unwrap_or_else(|| "-".into())
        );
    }
    println!("(ratios are to the best known tour of each instance: the reference search, 8 restarts x 400");
    println!(" kicks of iterated 2-opt/Or-opt, exact below 10 ROIs, or any router that found a shorter one)");
    println!(
        "\ndynamic case: {dyn_seeds} missions, ROIs revealed as the 40 m sweep's footprint passes over them"
    );
    println!(
        "{:<10} {:>14} {:>9} {:>13} {:>12}",
        "router", "mission (s)", "replans", "replan mean", "replan p99"
    );
    for r in &dynamic_rows {
        println!(
            "{:<10} {:>14.1} {:>9.1} {:>10.0} us {:>9.0} us",
            r.router, r.mean_mission_s, r.mean_replans, r.replan_mean_us, r.replan_p99_us
        );
    }
    println!("\nscaling: one new ROI into N already routed");
    println!(
        "{:<10} {:>8} {:>13} {:>12}",
        "router", "pending", "replan mean", "replan p99"
    );
    for r in &scaling_rows {
        println!(
            "{:<10} {:>8} {:>10.0} us {:>9.0} us",
            r.router, r.pending, r.replan_mean_us, r.replan_p99_us
        );
    }
    Ok(())
}
