#!/bin/sh
# Builds the seed corpus: every golden blob, in both modes (mode byte 0 = as is,
# 1 = body with the CRC re-appended by the target).
set -e
cd "$(dirname "$0")"
mkdir -p corpus/from_blob
for f in ../tests/data/*int8.blob; do  # f32 blobs exceed -max_len
  n=$(basename "$f" .blob)
  { printf '\000'; cat "$f"; } > "corpus/from_blob/$n-raw"
  { printf '\001'; head -c -4 "$f"; } > "corpus/from_blob/$n-sealed"
done
