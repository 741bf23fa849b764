//! `olivar bag info`: what a ROS 2 bag holds, like `ros2 bag info`.

use anyhow::Context;
use olivar::io::bag::{BagSettings, read_info};
use std::path::PathBuf;
use std::process::ExitCode;

/// Arguments of `olivar bag`.
#[derive(clap::Args, Debug, Clone)]
pub struct Args {
    #[command(subcommand)]
    command: Command,
}

#[derive(clap::Subcommand, Debug, Clone)]
enum Command {
    /// List the topics, types, message counts, time span and beam counts of a bag (.mcap).
    Info {
        /// The bag.
        bag: PathBuf,
    },
}

/// Run `olivar bag`.
pub fn run(args: &Args) -> anyhow::Result<ExitCode> {
    let Command::Info { bag } = &args.command;
    let info = read_info(bag, &BagSettings::default())
        .with_context(|| format!("reading {}", bag.display()))?;
    let size = std::fs::metadata(bag).map(|m| m.len()).unwrap_or(0);
    let (t0, t1) = info
        .topics
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), t| {
            (a.min(t.first_log_s), b.max(t.last_log_s))
        });
    println!("Files:         {}", bag.display());
    println!("Bag size:      {:.1} MiB", size as f64 / (1 << 20) as f64);
    println!("Storage id:    mcap");
    if info.messages > 0 {
        println!("Duration:      {:.3} s", t1 - t0);
        println!("Start:         {t0:.3} s");
        println!("End:           {t1:.3} s");
    }
    println!("Messages:      {}", info.messages);
    println!("Topic information:");
    for t in &info.topics {
        let mut extra = String::new();
        if let Some((lo, hi)) = t.beams {
            if lo == hi {
                extra.push_str(&format!(" | Beams: {lo}"));
            } else {
                extra.push_str(&format!(" | Beams: {lo}..{hi}"));
            }
        }
        if let Some((a, b)) = t.stamps_s {
            extra.push_str(&format!(" | Stamps: {a:.3}..{b:.3} s"));
        }
        if let Some(f) = &t.frame_id {
            extra.push_str(&format!(" | Frame: {f}"));
        }
        println!(
            "  Topic: {} | Type: {} | Count: {} | Serialization Format: {}{extra}",
            t.topic,
            if t.msg_type.is_empty() {
                "(no schema)"
            } else {
                &t.msg_type
            },
            t.count,
            t.encoding
        );
        if let Some(p) = t.problem() {
            println!("    problem: {p}");
        }
    }
    if !info.static_transforms.is_empty() {
        println!("Static transforms (/tf_static):");
        for t in &info.static_transforms {
            let [x, y, z] = t.translation_m;
            println!(
                "  {} -> {} | Translation: {x:.3}, {y:.3}, {z:.3} m | Rotation (x, y, z, w): {:.4}, {:.4}, {:.4}, {:.4}",
                t.parent, t.child, t.rotation[0], t.rotation[1], t.rotation[2], t.rotation[3]
            );
        }
    }
    if let Some(s) = &info.stopped {
        eprintln!("warning: {}: {s}", bag.display());
    }
    Ok(ExitCode::SUCCESS)
}
