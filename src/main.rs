//! The `m2dm` command line. See `m2dm --help`.

use std::process::ExitCode;

use clap::Parser;

/// mimalloc keeps freed memory for reuse where glibc returns it to the OS and zeroes it again (see Cargo.toml).
#[global_allocator]
static GLOBAL: mimalloc::MiMalloc = mimalloc::MiMalloc;

/// mimalloc's `purge_delay` option (`mi_option_purge_delay` in mimalloc 3's `mi_option_e`; the Rust bindings name
/// no constant for it).
const MI_OPTION_PURGE_DELAY: libmimalloc_sys::mi_option_t = 15;

/// Keeps freed memory in the process for reuse, unless `MIMALLOC_PURGE_DELAY` says otherwise.
///
/// mimalloc hands memory that has been free for a while (`purge_delay`, 1 s) back to the OS, and the OS zeroes it
/// again when it is next touched. A training step of the paper-size denoiser takes seconds, so its temporaries
/// were handed back and faulted in again every step: 12.6% of the step's profile was the kernel clearing pages,
/// and the step is about 15% faster without it, for 5 to 14% more peak memory.
fn keep_freed_memory() {
    if std::env::var_os("MIMALLOC_PURGE_DELAY").is_some() {
        return;
    }
    // SAFETY: `mi_option_set` stores an integer in mimalloc's table of options, which mimalloc reads whenever it
    // decides to purge; it may be called at any time, from any thread. For `purge_delay` every value is valid, and
    // -1 means never. `tests::the_purge_delay_is_mimallocs_option_15` checks the index against the option's default.
    #[allow(unsafe_code)]
    unsafe {
        libmimalloc_sys::mi_option_set(MI_OPTION_PURGE_DELAY, -1);
    }
}

fn main() -> ExitCode {
    keep_freed_memory();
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

#[cfg(test)]
mod tests {
    use super::*;

    /// mimalloc 3's default `purge_delay` is 1000 ms, and no other option of its enumeration defaults to 1000: an
    /// index that no longer names the option fails here (the test binary uses the same mimalloc).
    #[test]
    fn the_purge_delay_is_mimallocs_option_15() {
        if std::env::var_os("MIMALLOC_PURGE_DELAY").is_some() {
            return;
        }
        // SAFETY: `mi_option_get` reads an integer from mimalloc's option table; any index below the option count
        // is valid, and 15 is below it in mimalloc 2 and 3.
        #[allow(unsafe_code)]
        let value = unsafe { libmimalloc_sys::mi_option_get(MI_OPTION_PURGE_DELAY) };
        assert_eq!(value, 1000, "mimalloc's option 15 is not purge_delay (1000 ms by default)");
    }
}
