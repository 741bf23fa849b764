//! `olivar simulate`.

use anyhow::Context;
use olivar::grove::Grove;
use olivar::io::bag::{BagWriter, BagWriterSettings, PlanarPose};
use olivar::io::scan_log::ScanLogWriter;
use olivar::perception::LogRecord;
use olivar::sim::{
    ClutterSettings, GrovePreset, Pose, RunSink, RunStatus, SensorPreset, SimSettings,
    generate_grove, simulate_into,
};
use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::PathBuf;
use std::process::ExitCode;

/// Arguments of `olivar simulate`.
#[derive(clap::Args, Debug, Clone)]
pub struct Args {
    /// Grove layout: paper-regular, paper-irregular, traditional-olive, intensive-olive,
    /// super-intensive, vineyard.
    #[arg(long, default_value = "paper-regular")]
    pub preset: String,
    /// Read the grove from a JSON file (serde of `Grove`) instead of generating a preset.
    #[arg(long)]
    pub grove: Option<PathBuf>,
    /// Override the preset's rows.
    #[arg(long, conflicts_with = "grove")]
    pub rows: Option<usize>,
    /// Override the preset's trees per row.
    #[arg(long, conflicts_with = "grove")]
    pub trees: Option<usize>,
    /// Scanner: lms200 (the paper's), lms1xx, utm30lx.
    #[arg(long, default_value = "lms200")]
    pub sensor: String,
    /// Seed of the grove, the clutter and the run.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Clutter objects (posts, weed stems) per grid site.
    #[arg(long, default_value_t = 0.0)]
    pub clutter: f64,
    /// Output directory (created).
    #[arg(long, default_value = "sim-out")]
    pub out_dir: PathBuf,
    /// Output format: jsonl (scans.jsonl, truth_poses.jsonl, odometry.jsonl) or mcap (a ROS 2
    /// bag run.mcap: /scan, /odom, /ground_truth and /olivar/phase; see docs/bags.md).
    #[arg(long, value_enum, default_value_t = Format::Jsonl)]
    pub format: Format,
    /// Leave olivar's navigation phases out (no `phase` in scans.jsonl, no /olivar/phase in
    /// the bag), like a robot's own log: `olivar map` then segments the run from odometry.
    #[arg(long)]
    pub no_phases: bool,
}

/// Output format of `olivar simulate`.
#[derive(clap::ValueEnum, Debug, Clone, Copy, PartialEq, Eq)]
pub enum Format {
    /// olivar's scan log and pose files (JSON lines).
    Jsonl,
    /// A ROS 2 bag (MCAP, CDR messages).
    Mcap,
}

impl Default for Args {
    fn default() -> Self {
        Args {
            preset: "paper-regular".into(),
            grove: None,
            rows: None,
            trees: None,
            sensor: "lms200".into(),
            seed: 1,
            clutter: 0.0,
            out_dir: PathBuf::from("sim-out"),
            format: Format::Jsonl,
            no_phases: false,
        }
    }
}

enum Output {
    Jsonl {
        scans: ScanLogWriter<BufWriter<File>>,
        truth: BufWriter<File>,
        odometry: BufWriter<File>,
    },
    Mcap(Box<BagWriter<BufWriter<File>>>),
}

struct FileSink {
    out: Output,
    error: Option<anyhow::Error>,
}

fn planar(p: Pose) -> PlanarPose {
    PlanarPose {
        stamp_s: p.stamp_s,
        x_m: p.x_m,
        y_m: p.y_m,
        heading_rad: p.heading_rad,
    }
}

impl RunSink for FileSink {
    fn record(&mut self, record: LogRecord, truth: Pose, odometry: Pose) -> bool {
        let result = (|| -> anyhow::Result<()> {
            match &mut self.out {
                Output::Jsonl {
                    scans,
                    truth: t,
                    odometry: o,
                } => {
                    scans.write(&record)?;
                    writeln!(t, "{}", serde_json::to_string(&truth)?)?;
                    writeln!(o, "{}", serde_json::to_string(&odometry)?)?;
                }
                Output::Mcap(bag) => bag.write(&record, planar(truth), planar(odometry))?,
            }
            Ok(())
        })();
        match result {
            Ok(()) => true,
            Err(e) => {
                self.error = Some(e);
                false
            }
        }
    }
}

fn create(dir: &std::path::Path, name: &str) -> anyhow::Result<BufWriter<File>> {
    let path = dir.join(name);
    Ok(BufWriter::new(File::create(&path).with_context(|| {
        format!("cannot create {}", path.display())
    })?))
}

/// Run `olivar simulate`.
pub fn run(args: &Args) -> anyhow::Result<ExitCode> {
    let grove: Grove = match &args.grove {
        Some(path) => {
            let text = std::fs::read_to_string(path)
                .with_context(|| format!("cannot read grove file {}", path.display()))?;
            let grove: Grove = olivar::json::from_str(&text)
                .with_context(|| format!("{} is not a grove JSON file", path.display()))?;
            olivar::sim::validate_grove(&grove)
                .with_context(|| format!("grove file {}", path.display()))?;
            grove
        }
        None => {
            let preset = GrovePreset::from_name(&args.preset).with_context(|| {
                let names: Vec<&str> = GrovePreset::ALL.iter().map(|p| p.name()).collect();
                format!(
                    "unknown preset {:?} (one of {})",
                    args.preset,
                    names.join(", ")
                )
            })?;
            let mut spec = preset.spec();
            if let Some(r) = args.rows {
                spec.rows = r;
            }
            if let Some(t) = args.trees {
                spec.trees_per_row = t;
            }
            generate_grove(&spec, args.seed)?
        }
    };
    let sensor = SensorPreset::from_name(&args.sensor).with_context(|| {
        format!(
            "unknown sensor {:?} (one of lms200, lms1xx, utm30lx)",
            args.sensor
        )
    })?;
    let settings = SimSettings {
        lidar: sensor.settings(),
        clutter: ClutterSettings {
            per_site: args.clutter,
            ..ClutterSettings::default()
        },
        ..SimSettings::default()
    };
    std::fs::create_dir_all(&args.out_dir)
        .with_context(|| format!("cannot create {}", args.out_dir.display()))?;
    let dir = args.out_dir.as_path();
    let mut grove_out = create(dir, "grove.json")?;
    serde_json::to_writer_pretty(&mut grove_out, &grove)?;
    grove_out.flush()?;
    let out = match args.format {
        Format::Jsonl => Output::Jsonl {
            scans: {
                let w = ScanLogWriter::new(
                    create(dir, "scans.jsonl")?,
                    settings.lidar.beams,
                    "olivar simulate",
                )?;
                if args.no_phases {
                    w.without_phases()
                } else {
                    w
                }
            },
            truth: create(dir, "truth_poses.jsonl")?,
            odometry: create(dir, "odometry.jsonl")?,
        },
        Format::Mcap => Output::Mcap(Box::new(BagWriter::new(
            create(dir, "run.mcap")?,
            BagWriterSettings {
                phases: !args.no_phases,
                ..BagWriterSettings::default()
            },
        )?)),
    };
    let mut sink = FileSink { out, error: None };
    let bar = indicatif::ProgressBar::new((grove.rows - 1) as u64);
    bar.set_style(
        indicatif::ProgressStyle::with_template(
            "{bar:40} {pos}/{len} corridors  {msg}  [{elapsed_precise}]",
        )
        .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
    );
    let (report, clutter) = simulate_into(&grove, &settings, args.seed, &mut sink, &mut |p| {
        bar.set_position(p.corridors_traversed as u64);
        bar.set_message(format!("t = {:.0} s, {} scans", p.sim_time_s, p.scans));
        true
    })?;
    bar.finish_and_clear();
    if let Some(e) = sink.error {
        return Err(e.context("writing the simulation output failed"));
    }
    let written = match sink.out {
        Output::Jsonl {
            scans,
            mut truth,
            mut odometry,
        } => {
            scans.finish()?;
            truth.flush()?;
            odometry.flush()?;
            "scans.jsonl, truth_poses.jsonl, odometry.jsonl"
        }
        Output::Mcap(bag) => {
            bag.finish()?.flush()?;
            "run.mcap"
        }
    };
    let mut out = create(dir, "clutter.json")?;
    serde_json::to_writer(&mut out, &clutter)?;
    out.flush()?;
    let mut out = create(dir, "report.json")?;
    serde_json::to_writer_pretty(&mut out, &report)?;
    out.flush()?;
    println!(
        "{:?}: {}/{} corridors, {} scans, {:.0} s simulated, {:.0} m driven, min clearance {:.3} m, \
         max lateral error {:.3} m (rms {:.3} m)",
        report.status,
        report.corridors_traversed,
        report.corridors,
        report.scans,
        report.duration_s,
        report.distance_m,
        report.min_clearance_m,
        report.max_lateral_error_m,
        report.rms_lateral_error_m
    );
    println!(
        "wrote grove.json, {written}, clutter.json, report.json to {}",
        dir.display()
    );
    Ok(if report.status == RunStatus::Completed {
        ExitCode::SUCCESS
    } else {
        ExitCode::FAILURE
    })
}
