#!/usr/bin/env bash
# Run m2dm's tests.
#
#   scripts/test.sh [CARGO TEST ARGS...]          every crate's tests, the CLI tests and the library example, on the
#                                                 ndarray backend, without the heavy ones (a few minutes)
#   scripts/test.sh --heavy [CARGO TEST ARGS...]  the heavy end-to-end checks only: the tests marked
#                                                 `#[ignore = "heavy: ..."]` (models that must learn, the demo and
#                                                 the evaluation end to end, seam roughness) and longer fuzzing
#   scripts/test.sh --wgpu [CARGO TEST ARGS...]   ndarray vs wgpu (tests/equivalence.rs), and generation, training
#                                                 and the basic commands of a binary built on the wgpu backend
#   scripts/test.sh --full [CARGO TEST ARGS...]   all three (what .ci/run runs)
#
# The default needs nothing but cargo; with node and npm on the machine it also installs npm's `gltf-validator`
# (the Khronos glTF-Validator, into $HOME/.cache/m2dm-npm) once, which checks every GLB the tests write
# (tests/export_gltf.rs skips that check loudly without it), and npm's `three` beside it, whose GLTFLoader plays
# our GLB in Chromium (tests/threejs_gltf.rs; with tests/studio_browser.rs it needs Debian's chromium and
# chromium-driver, and skips loudly without them). `--wgpu` first installs, on Debian/Ubuntu, Mesa's software Vulkan driver
# (lavapipe), which gives wgpu an adapter on machines without a GPU. It is a second build of burn and the
# workspace (the backend is chosen at compile time, DESIGN.md §9), which is why the default leaves it out. Extra
# arguments go to every `cargo test`.
set -euo pipefail
cd "$(dirname "$0")/.."

mode=fast
case "${1:-}" in
    --heavy) mode=heavy; shift ;;
    --wgpu) mode=wgpu; shift ;;
    --full) mode=full; shift ;;
esac

# The library example (examples/generate.rs) runs too: text to joints with the shipped model, from Rust. `cargo
# test` has built it with the features of the whole workspace; `cargo run --example` would build it again with the
# root package's own.
example_out="$(mktemp -d)"
trap 'rm -rf "$example_out"' EXIT
target_dir="${CARGO_TARGET_DIR:-$(cargo metadata --no-deps --format-version 1 | sed -n 's/.*"target_directory":"\([^"]*\)".*/\1/p')}"

# Ignored tests that are not heavy checks: they need what this machine may not have.
not_heavy=(--skip wgpu_equivalence --skip minilm_real_weights_match_sentence_transformers)

validator_dir="$HOME/.cache/m2dm-npm"
if [ ! -d "$validator_dir/node_modules/gltf-validator" ] && command -v npm >/dev/null 2>&1; then
    echo "installing npm's gltf-validator into $validator_dir (the Khronos glTF-Validator, for tests/export_gltf.rs)" >&2
    mkdir -p "$validator_dir"
    npm install --prefix "$validator_dir" --no-audit --no-fund --silent gltf-validator@2.0.0-dev.3.10 >&2 \
        || echo "warning: could not install gltf-validator; tests/export_gltf.rs will skip the validator" >&2
fi
if [ ! -d "$validator_dir/node_modules/three" ] && command -v npm >/dev/null 2>&1; then
    echo "installing npm's three into $validator_dir (three.js's GLTFLoader in Chromium, for tests/threejs_gltf.rs)" >&2
    mkdir -p "$validator_dir"
    npm install --prefix "$validator_dir" --no-audit --no-fund --silent three@0.187.0 >&2 \
        || echo "warning: could not install three; tests/threejs_gltf.rs will skip" >&2
fi
export M2DM_GLTF_VALIDATOR="${M2DM_GLTF_VALIDATOR:-$validator_dir/node_modules}"

if [ "$mode" = fast ] || [ "$mode" = full ]; then
    cargo test --workspace "$@"
    "$target_dir/debug/examples/generate" "a person walks forward" "$example_out/joints.npy"
fi
if [ "$mode" = heavy ] || [ "$mode" = full ]; then
    cargo test --workspace "$@" -- --ignored "${not_heavy[@]}"
    M2DM_FUZZ_SECONDS=20 cargo test --workspace --test fuzz "$@"
fi
if [ "$mode" = fast ] || [ "$mode" = heavy ]; then
    exit 0
fi

packages=(mesa-vulkan-drivers libvulkan1)
missing=()
if command -v dpkg >/dev/null 2>&1; then
    for p in "${packages[@]}"; do
        dpkg -s "$p" >/dev/null 2>&1 || missing+=("$p")
    done
fi
if ((${#missing[@]})); then
    sudo=""
    if [ "$(id -u)" -ne 0 ]; then sudo="sudo"; fi
    echo "installing ${missing[*]} (software Vulkan for the wgpu equivalence tests)" >&2
    $sudo apt-get update -qq
    DEBIAN_FRONTEND=noninteractive $sudo apt-get install -y -qq --no-install-recommends "${missing[@]}"
fi

# With lavapipe installed, a missing wgpu adapter is a failure, not a skip.
export M2DM_REQUIRE_WGPU="${M2DM_REQUIRE_WGPU:-1}"
# lavapipe complains on stderr when there is no runtime directory (CI has none).
export XDG_RUNTIME_DIR="${XDG_RUNTIME_DIR:-$(mktemp -d)}"
cargo test --features wgpu --test equivalence --test default_model --test cli --test train_cli "$@"
cargo run --quiet --features wgpu --example generate -- "a person walks forward" "$example_out/joints.npy"
