# Sourced by gpu-train.sh and gpu-train-lineage.sh: a runtime folder for Vulkan, and $bin, the
# i2uv binary: with I2UV_PREBUILT, the prebuilt one from that folder (benches/device-pack.sh, for a
# machine without a Rust toolchain), else the one built here.
export XDG_RUNTIME_DIR="${XDG_RUNTIME_DIR:-/tmp/xdg-runtime}"
mkdir -p "$XDG_RUNTIME_DIR" && chmod 700 "$XDG_RUNTIME_DIR"
if [ -n "${I2UV_PREBUILT:-}" ]; then
    source benches/device-unpack.sh "$I2UV_PREBUILT"
else
    cargo build --release --locked
    bin=./target/release/i2uv
fi
