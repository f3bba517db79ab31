#!/bin/sh
# Regenerates the sample logs exactly (the simulator is deterministic for a given seed).
set -e
cd "$(dirname "$0")"
appmap record sim --set office --projection panoramic -o office.mcap
appmap record sim --set office --projection catadioptric --size 320 --compressed jpeg \
    -o office_catadioptric.mcap
