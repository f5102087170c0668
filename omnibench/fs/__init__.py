"""File-system safety shared by every command: atomic writes with recognisable temp names
(:mod:`.atomic`), outputs that never land on inputs (:mod:`.guard`), folder locks (:mod:`.lock`) and
content fingerprints of input files for resume checks (:mod:`.fingerprint`)."""
