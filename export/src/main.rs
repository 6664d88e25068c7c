//! `export` CLI: quantise checkpoints into blobs, inspect blobs.

use std::path::PathBuf;
use std::process::ExitCode;

use clap::{Parser, Subcommand, ValueEnum};
use export::{
    Calibration, Checkpoint, ExportError, Precision, inspect, quant_report, read, write_atomic,
    write_blob,
};
use policy_core::ModelKind;

#[derive(Parser)]
#[command(
    name = "export",
    about = "Turn float checkpoints into policy-core blobs, and inspect blobs"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Clone, Copy, ValueEnum)]
enum PrecisionArg {
    F32,
    Int8,
}

impl From<PrecisionArg> for Precision {
    fn from(p: PrecisionArg) -> Self {
        match p {
            PrecisionArg::F32 => Precision::F32,
            PrecisionArg::Int8 => Precision::Int8,
        }
    }
}

#[derive(Clone, Copy, ValueEnum)]
enum KindArg {
    Deployed,
    EndToEnd,
    Behaviours,
}

impl From<KindArg> for ModelKind {
    fn from(k: KindArg) -> Self {
        match k {
            KindArg::Deployed => ModelKind::Deployed,
            KindArg::EndToEnd => ModelKind::EndToEnd,
            KindArg::Behaviours => ModelKind::Behaviours,
        }
    }
}

#[derive(clap::Args)]
struct CalibrationArgs {
    /// Calibration observations: JSON array of 28-float arrays, or JSON lines (arrays, or
    /// replay lines with `observation` + `desired_goal`). Synthetic when absent.
    #[arg(long)]
    calibration: Option<PathBuf>,
    /// Number of synthetic calibration observations.
    #[arg(long, default_value_t = 1000)]
    synthetic: usize,
    /// Write the quantisation report as JSON here (atomically).
    #[arg(long)]
    report: Option<PathBuf>,
}

#[derive(Subcommand)]
enum Command {
    /// Encode a checkpoint as a blob and print the quantisation error report.
    Quantize {
        /// Weights (safetensors, F32, PyTorch names).
        #[arg(long)]
        checkpoint: PathBuf,
        /// Metadata JSON.
        #[arg(long)]
        meta: PathBuf,
        /// Weight precision.
        #[arg(long, value_enum)]
        precision: PrecisionArg,
        /// Output blob (written atomically).
        #[arg(long)]
        out: PathBuf,
        #[command(flatten)]
        calibration: CalibrationArgs,
    },
    /// Show a blob's header, tensors, sizes and CRC; with a checkpoint, its quantisation error.
    Inspect {
        /// The blob.
        blob: PathBuf,
        /// Checkpoint to compare against (needs --meta).
        #[arg(long, requires = "meta")]
        checkpoint: Option<PathBuf>,
        /// Metadata JSON of the checkpoint.
        #[arg(long, requires = "checkpoint")]
        meta: Option<PathBuf>,
        #[command(flatten)]
        calibration: CalibrationArgs,
    },
    /// Write a checkpoint with seeded random weights (for tests and demos before training).
    RandomCheckpoint {
        /// Model kind.
        #[arg(long, value_enum, default_value = "deployed")]
        kind: KindArg,
        /// Seed.
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Output weights path.
        #[arg(long)]
        checkpoint: PathBuf,
        /// Output metadata path.
        #[arg(long)]
        meta: PathBuf,
    },
}

fn main() -> ExitCode {
    match run(Cli::parse()) {
        Ok(code) => code,
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::from(2)
        }
    }
}

fn report(ck: &Checkpoint, blob: &[u8], args: &CalibrationArgs) -> Result<(), ExportError> {
    let cal = match &args.calibration {
        Some(p) => Calibration::load(p)?,
        None => Calibration::synthetic(ck, args.synthetic, 0),
    };
    let r = quant_report(ck, blob, &cal)?;
    println!("{r}");
    if let Some(path) = &args.report {
        let json = serde_json::to_vec_pretty(&r).map_err(|source| ExportError::Json {
            path: path.clone(),
            source,
        })?;
        write_atomic(path, &json)?;
    }
    Ok(())
}

fn run(cli: Cli) -> Result<ExitCode, ExportError> {
    match cli.command {
        Command::Quantize {
            checkpoint,
            meta,
            precision,
            out,
            calibration,
        } => {
            let ck = Checkpoint::load(&checkpoint, &meta)?;
            let blob = write_blob(&ck, precision.into(), &out)?;
            let info = inspect(&blob).map_err(ExportError::SelfCheck)?;
            println!(
                "wrote {} ({} B, {} {}, crc {:#010x})",
                out.display(),
                blob.len(),
                info.kind,
                info.precision,
                info.stored_crc
            );
            report(&ck, &blob, &calibration)?;
            Ok(ExitCode::SUCCESS)
        }
        Command::Inspect {
            blob,
            checkpoint,
            meta,
            calibration,
        } => {
            let bytes = read(&blob)?;
            let info = inspect(&bytes).map_err(ExportError::Blob)?;
            println!("{}: {info}", blob.display());
            if let (Some(c), Some(m)) = (checkpoint, meta)
                && info.valid()
            {
                let ck = Checkpoint::load(&c, &m)?;
                report(&ck, &bytes, &calibration)?;
            }
            Ok(if info.valid() {
                ExitCode::SUCCESS
            } else {
                ExitCode::from(1)
            })
        }
        Command::RandomCheckpoint {
            kind,
            seed,
            checkpoint,
            meta,
        } => {
            Checkpoint::random(kind.into(), seed).save(&checkpoint, &meta)?;
            println!("wrote {} and {}", checkpoint.display(), meta.display());
            Ok(ExitCode::SUCCESS)
        }
    }
}
