//! The `m2dm` command line. See `m2dm --help`.

use std::process::ExitCode;

use clap::Parser;

/// mimalloc keeps freed memory for reuse where glibc returns it to the OS and zeroes it again (see Cargo.toml).
#[global_allocator]
static GLOBAL: mimalloc::MiMalloc = mimalloc::MiMalloc;

fn main() -> ExitCode {
    let args = m2dm::cli::Cli::parse();
    match m2dm::backend::run_in_compute_pool(|| m2dm::cli::run(args)).and_then(|result| result) {
        Ok(code) => code,
        Err(err) => {
            eprintln!("error: {err}");
            for cause in err.chain().skip(1) {
                eprintln!("  caused by: {cause}");
            }
            ExitCode::FAILURE
        }
    }
}
