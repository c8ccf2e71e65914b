//! `sim_agent`: the simulated world's command line.

use std::path::PathBuf;

use anyhow::{Context, Result};
use clap::{Parser, Subcommand};

#[derive(Parser)]
#[command(name = "sim_agent", version, about = "osvp simulated world")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Writes a procedurally generated textured test object (OBJ + MTL + PNG).
    GenerateObject {
        /// Output OBJ path.
        #[arg(long)]
        out: PathBuf,
        /// Radius of the object.
        #[arg(long, default_value_t = 1.0)]
        radius: f64,
    },
}

fn main() -> std::process::ExitCode {
    match run() {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(err) => {
            eprintln!("error: {err:#}");
            std::process::ExitCode::FAILURE
        }
    }
}

fn run() -> Result<()> {
    match Cli::parse().command {
        Command::GenerateObject { out, radius } => {
            if let Some(dir) = out.parent().filter(|d| !d.as_os_str().is_empty()) {
                std::fs::create_dir_all(dir)
                    .with_context(|| format!("creating {}", dir.display()))?;
            }
            let mesh = protocol::shapes::textured_blob(radius);
            protocol::mesh_io::write_obj(&mesh, &out)?;
            println!("wrote {}", out.display());
            Ok(())
        }
    }
}
