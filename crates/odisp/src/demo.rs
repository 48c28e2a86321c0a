//! `odisp demo`: a tour of the data side: synthesise a small stereo dataset with the built-in
//! generator and check it. (The main job, detection, is `odisp detect`.)

use crate::progress::bar;
use anyhow::{bail, Result};
use odisp_data::dataset::{check, Dataset};
use odisp_data::synth::{write_dataset, SynthConfig};
use std::path::PathBuf;
use std::process::ExitCode;

const MARKER: &str = ".odisp-demo";

#[derive(clap::Args)]
pub struct Args {
    /// Where to write the demo dataset (re-used on later runs; it is only replaced if odisp made it)
    #[arg(long, default_value = "odisp-demo")]
    pub out: PathBuf,
    /// Number of stereo pairs
    #[arg(long, default_value_t = 20)]
    pub count: usize,
}

pub fn run(a: Args) -> Result<ExitCode> {
    let ours = a.out.join(MARKER).is_file();
    if a.out.exists() && !ours && std::fs::read_dir(&a.out)?.next().is_some() {
        bail!(
            "{} exists and was not made by `odisp demo`; choose another --out",
            a.out.display()
        );
    }
    let cfg = SynthConfig {
        count: a.count.max(1),
        ..SynthConfig::default()
    };
    println!(
        "1/2 synthesising {} stereo pairs (640x320 per eye, seed {}) into {}",
        cfg.count,
        cfg.seed,
        a.out.display()
    );
    let pb = bar(cfg.count as u64, "synth");
    let s = write_dataset(&cfg, &a.out, true, &|| pb.inc(1))?;
    pb.finish_and_clear();
    std::fs::write(a.out.join(MARKER), "made by odisp demo\n")?;
    println!("    {}", odisp_core::plural::count_s(s.objects, "object"));
    println!("2/2 checking the dataset");
    let ds = Dataset::open(&a.out)?;
    let r = check(&ds, &|| {});
    crate::dataset::print_report(&r, false);
    println!(
        "\nLook at {}/JPEGImages/*.png (left eye on top) and {}/Annotations/*.xml.",
        a.out.display(),
        a.out.display()
    );
    Ok(if r.problems.is_empty() {
        ExitCode::SUCCESS
    } else {
        ExitCode::from(1)
    })
}
