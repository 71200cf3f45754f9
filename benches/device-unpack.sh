# Sourced by gpu.sh and device-bin.sh with I2UV_PREBUILT's folder (benches/device-pack.sh): unpacks
# the binaries into $prebuilt, sets $bin, links the source path the tests were built in, and
# unpacks the Vulkan loader where the machine has none.
pack="$1"
prebuilt=/tmp/i2uv-prebuilt/bin
if [ ! -x "$prebuilt/i2uv" ]; then
    mkdir -p /tmp/i2uv-prebuilt
    python3 -c 'import sys, tarfile; tarfile.open(sys.argv[1]).extractall(sys.argv[2])' \
        "$pack/bins.tar.xz" /tmp/i2uv-prebuilt
fi
bin="$prebuilt/i2uv"
echo "binaries of commit $(cat "$prebuilt/commit")" >&2
manifest=$(cat "$prebuilt/manifest-dir")
if [ ! -e "$manifest/Cargo.toml" ]; then
    mkdir -p "$(dirname "$manifest")"
    ln -sfn "$PWD" "$manifest"
fi
# grep -q would close the pipe early, which pipefail counts as a failure.
if ! ldconfig -p | grep libvulkan.so.1 > /dev/null; then
    for f in "$pack"/gl/*.deb; do dpkg -x "$f" /; done
    ldconfig
fi
if [ -z "${VK_DRIVER_FILES:-}" ] && [ -f /usr/local/nvidia/share/vulkan/icd.d/nvidia_icd.json ]; then
    export VK_DRIVER_FILES=/usr/local/nvidia/share/vulkan/icd.d/nvidia_icd.json
fi
