#!/usr/bin/env bash
# Make Docker usable for tests/test_gradescope_docker.py: install Debian's docker.io and
# mmdebstrap when missing (apt, as root or with sudo -n), start dockerd when it is not
# running, and wait until `docker info` answers. Safe to run again: it does nothing when all
# is in place. Exit status 0 when Docker answers, 1 otherwise (the reason on stderr).
#   bash tests/gradescope_docker/provision.sh [LOGDIR]
set -uo pipefail
LOG="${1:-${TMPDIR:-/tmp}}"
mkdir -p "$LOG"
SUDO=""; [ "$(id -u)" -eq 0 ] || SUDO="sudo -n"
say() { echo "gradescope-docker: $*" >&2; }

missing=()
command -v dockerd >/dev/null 2>&1 || [ -x /usr/sbin/dockerd ] || missing+=(docker.io)
command -v mmdebstrap >/dev/null 2>&1 || missing+=(mmdebstrap)
command -v capsh >/dev/null 2>&1 || [ -x /usr/sbin/capsh ] || missing+=(libcap2-bin)   # the emulation
if [ ${#missing[@]} -gt 0 ]; then
  if command -v apt-get >/dev/null 2>&1; then
    say "installing ${missing[*]} (apt-get; log $LOG/day4-docker-apt.log)"
    if ! { timeout 900 $SUDO apt-get update -q -o Acquire::Retries=3 &&
           DEBIAN_FRONTEND=noninteractive timeout 1200 $SUDO apt-get install -y -q \
             -o Acquire::Retries=3 "${missing[@]}"; } >"$LOG/day4-docker-apt.log" 2>&1; then
      say "could not install ${missing[*]} (see $LOG/day4-docker-apt.log)"
    fi
  else
    say "no apt-get: cannot install ${missing[*]}"
  fi
fi

PATH="$PATH:/usr/sbin:/sbin"
command -v docker >/dev/null 2>&1 || { say "no docker client"; exit 1; }
if timeout 20 docker info >/dev/null 2>&1; then exit 0; fi
command -v dockerd >/dev/null 2>&1 || { say "no dockerd"; exit 1; }
[ "$(id -u)" -eq 0 ] || { say "dockerd is not running and starting it needs root"; exit 1; }
say "starting dockerd (log $LOG/day4-dockerd.log)"
# Detached from this shell's session so it outlives the test run that started it.
setsid nohup dockerd >"$LOG/day4-dockerd.log" 2>&1 < /dev/null &
for _ in $(seq 1 60); do
  if timeout 10 docker info >/dev/null 2>&1; then exit 0; fi
  sleep 1
done
say "dockerd did not answer within 60 s (see $LOG/day4-dockerd.log)"
exit 1
