# Sourced by the test scripts that install Debian packages where missing.
#
#   apt_install PKG...   install the packages (no recommends), refreshing the
#                        package lists once if the first try fails; non-zero
#                        status when they cannot be installed (the caller skips)
apt_install() {
    local install=(env DEBIAN_FRONTEND=noninteractive timeout 900 apt-get install -y -q --no-install-recommends "$@")
    "${install[@]}" >&2 || { timeout 600 apt-get update -q >&2 && "${install[@]}" >&2; }
}
