#!/usr/bin/env bash
# A throw-away PostgreSQL server for the store tests, from Debian's own package.
#
# Source it (as root on a Debian machine):   . .ci/postgres.sh
# It installs `postgresql` if missing, starts a private cluster on 127.0.0.1 (its own data folder and port,
# so a system cluster is never touched), creates a user and a database, and exports
# MAVCAL_TEST_PG_URL=postgresql+psycopg://USER:PW@127.0.0.1:PORT/DB (also printed).
# Idempotent: a second run finds the server up and only re-exports the URL (well under a second).
# Settings: MAVCAL_PG_DIR (default /tmp/mavcal-pg), MAVCAL_PG_PORT (default 54329).

_mavcal_pg() {  # runs in its own bash: its options never leak into the caller; prints only the URL
    set -euo pipefail
    local dir="${MAVCAL_PG_DIR:-/tmp/mavcal-pg}" port="${MAVCAL_PG_PORT:-54329}"
    local user=mavcal password=mavcal db=mavcal_test bin

    if ! ls /usr/lib/postgresql/*/bin/initdb >/dev/null 2>&1; then
        export DEBIAN_FRONTEND=noninteractive
        apt-get update -qq >&2
        apt-get install -y -qq postgresql >/dev/null
    fi
    bin="$(dirname "$(ls -d /usr/lib/postgresql/*/bin/initdb | sort -V | tail -n 1)")"
    run_pg() { if [ "$(id -u)" = 0 ]; then runuser -u postgres -- "$@"; else "$@"; fi; }

    if [ ! -s "$dir/data/PG_VERSION" ]; then
        mkdir -p "$dir"
        [ "$(id -u)" = 0 ] && chown postgres: "$dir"
        run_pg "$bin/initdb" -D "$dir/data" -U postgres --auth=trust -E UTF8 >"$dir/initdb.log"
    fi
    if ! run_pg "$bin/pg_ctl" -D "$dir/data" status >/dev/null 2>&1; then
        run_pg "$bin/pg_ctl" -D "$dir/data" -l "$dir/server.log" -w -t 60 \
            -o "-h 127.0.0.1 -p $port -k $dir" start >/dev/null
    fi
    local psql=("$bin/psql" -h 127.0.0.1 -p "$port" -U postgres -v ON_ERROR_STOP=1 -qAt)
    if [ "$("${psql[@]}" -c "SELECT 1 FROM pg_roles WHERE rolname='$user'")" != 1 ]; then
        "${psql[@]}" -c "CREATE ROLE $user LOGIN PASSWORD '$password'" >&2
    fi
    if [ "$("${psql[@]}" -c "SELECT 1 FROM pg_database WHERE datname='$db'")" != 1 ]; then
        "${psql[@]}" -c "CREATE DATABASE $db OWNER $user" >&2
    fi
    echo "postgresql+psycopg://$user:$password@127.0.0.1:$port/$db"
}

# a separate bash so that errexit holds inside (an `if` would switch it off) and nothing leaks out
if _mavcal_pg_url="$(bash -c "$(declare -f _mavcal_pg); _mavcal_pg")"; then
    export MAVCAL_TEST_PG_URL="$_mavcal_pg_url"
    echo "MAVCAL_TEST_PG_URL=$MAVCAL_TEST_PG_URL"
    unset -f _mavcal_pg
    unset _mavcal_pg_url
else
    echo ".ci/postgres.sh: could not start PostgreSQL" >&2
    unset -f _mavcal_pg
    return 1 2>/dev/null || exit 1
fi
