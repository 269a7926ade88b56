//! The `rpb` binary: everything is in the library; see `rpb --help`.

fn main() -> std::process::ExitCode {
    // A build of the kernels that cannot run (an unknown `RPB_KERNELS`, or one this CPU
    // lacks) is bad input: refused before anything runs.
    if let Err(e) = rpb::core::lanes::Kernels::from_env() {
        eprintln!("error: {e}");
        return std::process::ExitCode::from(2);
    }
    rpb::cli::main()
}
