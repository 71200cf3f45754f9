fn main() -> std::process::ExitCode {
    i2uv::cli::main()
}
