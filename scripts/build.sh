# Sourced by the other scripts: build the workspace once, in the one configuration
# that `cargo test --release --workspace` uses (binaries and tests together), and
# set BIN to the folder holding `dataset-gen` and `trainer`. Building the binaries
# on their own (`cargo run -p ...`) would resolve other dependency features and
# compile much of the tree a second time.
cargo test --release --workspace --no-run -q
BIN="$(cargo metadata --format-version 1 --no-deps |
    python3 -c 'import json, sys; print(json.load(sys.stdin)["target_directory"])')/release"
export BIN
