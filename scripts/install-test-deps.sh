#!/usr/bin/env bash
# Install what the browser test of the Rerun web viewer needs, and turn Rerun's analytics off.
#
#   bash scripts/install-test-deps.sh        # as root (CI), or a user who may run sudo
#   PYTHON=/path/to/venv/bin/python SVFDI_CHROMIUM=/path/to/chrome bash scripts/install-test-deps.sh
#
# The browser is Debian's `chromium` package: it ships SwiftShader (software Vulkan/WebGL through
# ANGLE), so the viewer renders with no GPU and no display. Ubuntu has no such package (its
# `chromium-browser` only installs a snap, which does not run in containers): there, point
# SVFDI_CHROMIUM at a Chrome or Chromium build. A working browser found first is used as it is.
#
# This script never fails the test command: when no browser can be had it prints why, writes the reason
# to $STATUS_FILE (below) and exits 0; the browser tests then skip with that reason. The first word of
# that file says whether this machine could not have a browser ("unavailable": no apt-get, no root, no
# package) or could and did not get one ("failed"); with SVFDI_REQUIRE_BROWSER=1 (set by .ci/run) the
# browser tests fail instead of skipping unless the machine cannot have one. It is quick when everything
# is in place (no apt call at all).
#
# Under `set -o pipefail` never pipe into `grep -q`: grep exits at the first match, the writer gets
# SIGPIPE and the pipeline fails although the text was there. Outputs are captured, then matched.
set -uo pipefail

STATUS_FILE="${XDG_CACHE_HOME:-$HOME/.cache}/svfdi-stream/browser-unavailable.txt"
REPO="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
PACKAGES=(chromium fonts-dejavu-core)

say() { echo "install-test-deps: $*" >&2; }

# A browser that really starts headless (a snap wrapper or a broken install does not).
works() {
    [[ -n $1 && -x $1 ]] || return 1
    case "$(readlink -f "$1")" in /snap/*) return 1 ;; esac
    local dom
    dom=$(timeout 60 "$1" --headless=new --no-sandbox --disable-gpu --no-first-run --user-data-dir="$(mktemp -d)" \
        --dump-dom 'data:text/html,<p>ok</p>' 2>/dev/null)
    [[ $dom == *'<p>ok</p>'* ]]
}

# Whether apt knows an installable chromium (a version as its candidate, not "(none)").
apt_has_chromium() {
    local policy
    policy=$(apt-cache policy chromium 2>/dev/null)
    [[ $policy =~ Candidate:\ [0-9] ]]
}

find_browser() {
    local c
    for c in "${SVFDI_CHROMIUM:-}" "$(command -v chromium)" "$(command -v chromium-browser)" \
             "$(command -v google-chrome)" "$(command -v google-chrome-stable)"; do
        if works "$c"; then echo "$c"; return 0; fi
    done
    return 1
}

install_apt() {
    if ! command -v apt-get >/dev/null 2>&1; then
        REASON="no apt-get on this machine; install Chromium and set SVFDI_CHROMIUM to its path"
        KIND=unavailable
        return 1
    fi
    local sudo=()
    if [[ $(id -u) -ne 0 ]]; then
        if command -v sudo >/dev/null 2>&1 && sudo -n true 2>/dev/null; then
            sudo=(sudo -n)
        else
            REASON="installing Chromium needs root or password-less sudo (run this script as root once)"
            KIND=unavailable
            return 1
        fi
    fi
    export DEBIAN_FRONTEND=noninteractive
    local has_candidate=1
    apt_has_chromium || has_candidate=0
    if [[ $has_candidate -eq 0 ]]; then
        say "apt-get update (the package lists do not know chromium yet)"
        timeout 600 "${sudo[@]}" apt-get update -q >/dev/null || say "apt-get update failed"
        if ! apt_has_chromium; then
            REASON="apt has no 'chromium' package here (Ubuntu ships it only as a snap, which does not run \
headless in containers); install Chrome or Chromium and set SVFDI_CHROMIUM to its path"
            KIND=unavailable
            return 1
        fi
        has_candidate=2  # lists are fresh
    fi
    local apt_install=(timeout 900 "${sudo[@]}" apt-get install -y -q --no-install-recommends "${PACKAGES[@]}")
    if ! "${apt_install[@]}" >/dev/null; then
        if [[ $has_candidate -eq 1 ]]; then  # stale lists: refresh once and retry
            say "apt-get install failed; refreshing the package lists and retrying"
            timeout 600 "${sudo[@]}" apt-get update -q >/dev/null
            "${apt_install[@]}" >/dev/null && return 0
        fi
        REASON="apt-get install ${PACKAGES[*]} failed (see the apt output above)"
        return 1
    fi
}

mkdir -p "$(dirname "$STATUS_FILE")" 2>/dev/null
REASON=""
KIND=failed  # the machine could have a browser unless install_apt finds it cannot
if browser=$(find_browser); then
    say "headless browser already works: $browser"
    rm -f "$STATUS_FILE"
elif install_apt && browser=$(find_browser); then
    say "installed ${PACKAGES[*]}; headless browser works: $browser"
    rm -f "$STATUS_FILE"
else
    [[ -n $REASON ]] || REASON="Chromium was installed but does not start headless (try: chromium --headless=new --no-sandbox --dump-dom about:blank)"
    say "NO BROWSER: $REASON. The Rerun web-viewer tests will skip."
    echo "$KIND: $REASON" >"$STATUS_FILE" 2>/dev/null || true
fi

# Rerun's CLI prints an analytics notice on its first run and can wait there: switch analytics off.
if [[ -z ${PYTHON:-} ]]; then
    for PYTHON in "${VIRTUAL_ENV:+$VIRTUAL_ENV/bin/python}" "$REPO/.venv/bin/python" python3; do
        [[ -n $PYTHON ]] && "$PYTHON" -c "import rerun_cli" 2>/dev/null && break
    done
fi
if "$PYTHON" -c "import rerun_cli" 2>/dev/null && "$PYTHON" -m rerun_cli analytics disable >/dev/null 2>&1; then
    say "rerun analytics disabled"
else
    say "$PYTHON has no rerun-sdk; run 'rerun analytics disable' once it is installed"
fi
exit 0
