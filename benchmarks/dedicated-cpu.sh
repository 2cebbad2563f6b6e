#!/usr/bin/env bash
# Give a benchmark a CPU of its own on a shared machine (cgroup v1 cpuset; needs root).
#
#   benchmarks/dedicated-cpu.sh start          # cpuset "bench" = CPU 0; everything else → CPU 1..
#   benchmarks/dedicated-cpu.sh run CMD...     # run CMD (and all it starts) on CPU 0
#   benchmarks/dedicated-cpu.sh stop           # every process back to all CPUs; cpusets removed
#
# `start` creates /sys/fs/cgroup/cpuset/bench (CPU 0) and .../work (the other CPUs), moves
# every process it can into "work" and leaves a small loop that moves strays there every 5 s
# (new processes inherit their parent's cpuset, so there are few). A benchmark that wants its
# daemon alone on CPU 0 but its clients elsewhere (bench_attack.py) runs in "work" and passes
# --daemon-cpuset /sys/fs/cgroup/cpuset/bench. This is how the "dedicated CPU" figures in
# docs/BENCHMARKS.md were made; it is the nearest a 2-vCPU VM gets to a board of its own.
set -euo pipefail
ROOT=/sys/fs/cgroup/cpuset
BENCH=$ROOT/bench
WORK=$ROOT/work
PIDFILE=/run/alice-dedicated-cpu.pid

need_cpuset() {
    if [[ ! -w $ROOT/cgroup.procs ]]; then
        echo "dedicated-cpu: $ROOT is not a writable cgroup v1 cpuset (run as root on a" \
            "machine with the cpuset controller mounted)" >&2
        exit 2
    fi
}

others() {  # "1" on 2 CPUs, "1-3" on 4
    local last
    last=$(($(nproc --all) - 1))
    if ((last < 1)); then
        echo "dedicated-cpu: one CPU only; nothing to dedicate" >&2
        exit 2
    fi
    if ((last == 1)); then echo 1; else echo "1-$last"; fi
}

herd() {  # move every process still in the root cpuset (not kernel threads) into "work"
    local d
    for d in /proc/[0-9]*; do
        grep -q ':cpuset:/$' "$d/cgroup" 2>/dev/null || continue
        [[ -n $(readlink "$d/exe" 2>/dev/null) ]] || continue
        echo "${d#/proc/}" > "$WORK/cgroup.procs" 2>/dev/null || true
    done
}

case ${1:-} in
start)
    need_cpuset
    mems=$(cat $ROOT/cpuset.mems)
    mkdir -p "$BENCH" "$WORK"
    echo 0 > "$BENCH/cpuset.cpus"
    echo "$mems" > "$BENCH/cpuset.mems"
    others > "$WORK/cpuset.cpus"
    echo "$mems" > "$WORK/cpuset.mems"
    herd
    if [[ -f $PIDFILE ]] && kill -0 "$(cat $PIDFILE)" 2>/dev/null; then
        echo "dedicated-cpu: already started (herder $(cat $PIDFILE))"
        exit 0
    fi
    (while true; do herd; sleep 5; done) > /dev/null 2>&1 &
    echo $! > $PIDFILE
    echo "dedicated-cpu: CPU 0 for $BENCH, CPUs $(cat "$WORK/cpuset.cpus") for everything else"
    ;;
run)
    shift
    [[ $# -gt 0 ]] || { echo "usage: $0 run CMD..." >&2; exit 2; }
    [[ -d $BENCH ]] || { echo "dedicated-cpu: not started ($0 start)" >&2; exit 2; }
    echo $$ > "$BENCH/cgroup.procs"
    exec "$@"
    ;;
stop)
    need_cpuset
    if [[ -f $PIDFILE ]]; then
        kill "$(cat $PIDFILE)" 2>/dev/null || true
        rm -f $PIDFILE
    fi
    for group in "$BENCH" "$WORK"; do
        [[ -d $group ]] || continue
        while read -r pid; do
            echo "$pid" > $ROOT/cgroup.procs 2>/dev/null || true
        done < "$group/cgroup.procs"
        rmdir "$group" 2>/dev/null || echo "dedicated-cpu: $group still has tasks" >&2
    done
    echo "dedicated-cpu: stopped"
    ;;
*)
    echo "usage: $0 start | run CMD... | stop" >&2
    exit 2
    ;;
esac
