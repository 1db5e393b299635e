"""The bottom layer every stage uses: errors, atomic outputs, locks, interrupts, checks,
provenance, the version, safe reading of untrusted files and the JPEG / depth-PNG codecs."""
