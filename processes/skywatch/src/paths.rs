//! Where things are: the stage binaries, the project's files, run ids.
use std::path::PathBuf;

use anyhow::{bail, Context, Result};
pub use skywatch_runtime::repo_file;

/// Folder holding the stage binaries (next to this executable).
pub fn bin_dir() -> Result<PathBuf> {
    let exe = std::env::current_exe().context("locating the skywatch executable")?;
    let dir = exe
        .parent()
        .context("executable has no folder")?
        .to_path_buf();
    for b in skywatch_runtime::STAGE_BINARIES {
        if !dir.join(b).exists() {
            bail!(
                "stage binary {} is missing (build with `cargo build --release` or run ./launch/skywatch)",
                dir.join(b).display()
            );
        }
    }
    Ok(dir)
}

/// A run id: `<name>-<UTC date>-<time>-<pid>`.
pub fn run_id(name: &str) -> String {
    let secs = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_secs())
        .unwrap_or(0) as i64;
    let (days, rem) = (secs.div_euclid(86_400), secs.rem_euclid(86_400));
    // Civil date from days since 1970-01-01 (proleptic Gregorian).
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z - era * 146_097;
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = doy - (153 * mp + 2) / 5 + 1;
    let m = if mp < 10 { mp + 3 } else { mp - 9 };
    let y = yoe + era * 400 + if m <= 2 { 1 } else { 0 };
    format!(
        "{name}-{y:04}{m:02}{d:02}-{:02}{:02}{:02}-{}",
        rem / 3600,
        (rem / 60) % 60,
        rem % 60,
        std::process::id()
    )
}

/// The configuration `config` names, else the project's file `default_rel`
/// (e.g. `launch/configs/demo.toml`), else the built-in defaults.
pub fn config_or(
    config: Option<&std::path::Path>,
    default_rel: &str,
) -> Result<skywatch_config::PipelineConfig> {
    use skywatch_config::PipelineConfig;
    Ok(
        match config.map(Into::into).or_else(|| repo_file(default_rel)) {
            Some(p) => PipelineConfig::load(&p)?,
            None => PipelineConfig::default(),
        },
    )
}
