#!/bin/sh
# What tests/test_sync_*.py (and `pothole bench sync.postgis`) need on Debian 12 (bookworm): a PostgreSQL
# server (initdb, pg_ctl), the PostGIS extension for it, and ogrinfo (gdal-bin) to open the GeoPackage and
# GeoJSON outputs with a standard reader. Idempotent: installs only what is missing. CI runs it as root.
set -eu
PGVER="${POTHOLE_PG_VERSION:-15}"
missing=""
[ -x "/usr/lib/postgresql/$PGVER/bin/initdb" ] || missing="$missing postgresql-$PGVER"
[ -f "/usr/share/postgresql/$PGVER/extension/postgis.control" ] || missing="$missing postgresql-$PGVER-postgis-3"
command -v ogrinfo >/dev/null 2>&1 || missing="$missing gdal-bin"
command -v runuser >/dev/null 2>&1 || missing="$missing util-linux"
if [ -z "$missing" ]; then
    echo "install-postgis: postgresql-$PGVER, postgis and ogrinfo already present"
    exit 0
fi
if [ "$(id -u)" != "0" ]; then
    echo "install-postgis: missing:$missing (run as root to install them)" >&2
    exit 1
fi
export DEBIAN_FRONTEND=noninteractive
apt-get update -qq
# shellcheck disable=SC2086
apt-get install -y -qq --no-install-recommends $missing
"/usr/lib/postgresql/$PGVER/bin/initdb" --version
ogrinfo --version
