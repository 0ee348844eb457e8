#!/usr/bin/env bash
# A throw-away PostgreSQL server for the register's tests (issue 27, docs/certificates.md).
#
#   scripts/pg-test-server.sh start DIR   initdb into DIR/data (as the postgres user: the
#                                         server refuses to run as root), start it on a
#                                         Unix socket in DIR/socket only (listen_addresses
#                                         = '': no TCP), create the role "accelcal" with a
#                                         random password (in DIR/pgpass, mode 600, libpq's
#                                         ~/.pgpass format) and the database "register"
#                                         owned by it; print shell assignments:
#                                           PGTEST_URL=postgresql://accelcal@/register?host=DIR/socket
#                                           PGTEST_PASSFILE=DIR/pgpass  PGTEST_PID=<postmaster>
#                                           PGTEST_ADMIN_URL=postgresql://postgres@/postgres?host=...
#   scripts/pg-test-server.sh stop DIR    stop that server by its PID (fast shutdown), wait
#                                         for it to exit, remove DIR
#
# Debian's `postgresql` package is installed when no server binary is found (apt-get
# update first; root). Authentication: "accelcal" by password (scram-sha-256), so that
# the tests can prove a wrong password fails and the right one never shows; the
# superuser "postgres" by trust on the socket, which lives in a folder only root and
# postgres can enter.
set -euo pipefail

say() { printf '[pg-test] %s\n' "$*" >&2; }
die() { printf '[pg-test] FAIL: %s\n' "$*" >&2; exit 1; }

cmd=${1:-}
DIR=${2:-}
[ -n "$cmd" ] && [ -n "$DIR" ] || die "usage: $0 start|stop DIR"

pgbin() {
    local d
    d=$(ls -d /usr/lib/postgresql/*/bin 2>/dev/null | sort -V | tail -n 1)
    [ -n "$d" ] && [ -x "$d/postgres" ] && echo "$d"
}

stop_server() {
    local pidfile="$DIR/data/postmaster.pid" pid
    [ -f "$pidfile" ] || { say "no server in $DIR"; rm -rf "$DIR"; return 0; }
    pid=$(head -n 1 "$pidfile")
    # SIGINT: fast shutdown (clients disconnected, transactions rolled back)
    kill -INT "$pid" 2>/dev/null || true
    for _ in $(seq 100); do kill -0 "$pid" 2>/dev/null || break; sleep 0.1; done
    if kill -0 "$pid" 2>/dev/null; then
        say "server $pid still up after 10 s: immediate shutdown"
        kill -QUIT "$pid" 2>/dev/null || true
        for _ in $(seq 50); do kill -0 "$pid" 2>/dev/null || break; sleep 0.1; done
    fi
    kill -0 "$pid" 2>/dev/null && die "server $pid does not stop"
    rm -rf "$DIR"
    say "stopped server $pid"
}

start_server() {
    [ "$(id -u)" = 0 ] || die "run as root (initdb and the server run as the postgres user)"
    local bin
    bin=$(pgbin || true)
    if [ -z "$bin" ]; then
        say "installing postgresql from Debian"
        export DEBIAN_FRONTEND=noninteractive
        apt-get update -q >/dev/null
        apt-get install -y -q -o DPkg::Lock::Timeout=300 postgresql >/dev/null
        bin=$(pgbin) || die "no PostgreSQL server binary after installing postgresql"
    fi
    id postgres >/dev/null 2>&1 || die "no postgres user (Debian's postgresql package makes it)"
    [ -e "$DIR/data" ] && die "$DIR/data exists: stop that server first"
    mkdir -p "$DIR/socket"
    chown postgres: "$DIR" "$DIR/socket"
    chmod 700 "$DIR" "$DIR/socket"
    local pw
    pw=$(head -c 24 /dev/urandom | od -An -tx1 | tr -d ' \n')
    runuser -u postgres -- "$bin/initdb" -D "$DIR/data" -U postgres -E UTF8 \
        --locale=C.UTF-8 --auth-local=trust --auth-host=reject >"$DIR/initdb.log" 2>&1 \
        || { cat "$DIR/initdb.log" >&2; die "initdb failed"; }
    cat >"$DIR/data/pg_hba.conf" <<EOF
# scripts/pg-test-server.sh: Unix socket only (no TCP is listened on)
local all postgres trust
local all all scram-sha-256
EOF
    runuser -u postgres -- "$bin/pg_ctl" -D "$DIR/data" -l "$DIR/server.log" -w -t 60 \
        -o "-c listen_addresses='' -k '$DIR/socket' -c fsync=off -c max_connections=40" \
        start >/dev/null || { tail -n 20 "$DIR/server.log" >&2; die "the server did not start"; }
    local psql=("$bin/psql" -X -q -v ON_ERROR_STOP=1 -h "$DIR/socket" -U postgres -d postgres)
    "${psql[@]}" -c "CREATE ROLE accelcal LOGIN PASSWORD '$pw'" >/dev/null
    "${psql[@]}" -c "CREATE DATABASE register OWNER accelcal" >/dev/null
    (umask 077 && printf '*:*:*:accelcal:%s\n' "$pw" >"$DIR/pgpass")
    local pid
    pid=$(head -n 1 "$DIR/data/postmaster.pid")
    say "server $pid up on $DIR/socket (no TCP)"
    printf 'PGTEST_URL=%s\n' "postgresql://accelcal@/register?host=$DIR/socket"
    printf 'PGTEST_ADMIN_URL=%s\n' "postgresql://postgres@/postgres?host=$DIR/socket"
    printf 'PGTEST_PASSFILE=%s\n' "$DIR/pgpass"
    printf 'PGTEST_PID=%s\n' "$pid"
}

case "$cmd" in
start) start_server ;;
stop) stop_server ;;
*) die "usage: $0 start|stop DIR" ;;
esac
