# swatch: the two commands a new user needs are `make demo` and `make test`.
# Each installs the system packages first when they are missing (scripts/setup.sh).

CARGO ?= cargo
# Where cargo puts its builds: CARGO_TARGET_DIR when set (as cargo itself reads it), else target/.
TARGET_DIR := $(if $(CARGO_TARGET_DIR),$(CARGO_TARGET_DIR),target)
SWATCH := $(TARGET_DIR)/release/swatch

.PHONY: setup build demo test bench clean install install-files fuzz

# Where `make install` puts the station: PREFIX/bin/swatch and PREFIX/share/swatch/calib.
PREFIX ?= /usr/local

setup:
	@bash scripts/setup.sh

build: setup
	$(CARGO) build --release

# A station that runs from any folder: the binary, and the calibration library beside it
# (PREFIX/share/swatch/calib, where the binary looks first; see README "Install").
install: build
	$(MAKE) --no-print-directory install-files PREFIX="$(PREFIX)" SWATCH="$(SWATCH)"

# The copying part of install, for an already built $(SWATCH) (the install test uses it).
install-files:
	install -d "$(DESTDIR)$(PREFIX)/bin" "$(DESTDIR)$(PREFIX)/share/swatch/calib/mesostructure"
	install -m 755 "$(SWATCH)" "$(DESTDIR)$(PREFIX)/bin/swatch"
	install -m 644 calib/colorchecker.toml "$(DESTDIR)$(PREFIX)/share/swatch/calib/"
	install -m 644 calib/mesostructure/* "$(DESTDIR)$(PREFIX)/share/swatch/calib/mesostructure/"

# Runs the station daemon once over the bundled sample inbox (tests/data: a bracketed capture
# with a colour chart and a merged-HDR one) and says where the packages are.
demo: build
	$(SWATCH) watch --once --inbox tests/data --outbox out
	@echo "material packages written to out/bracketed_capture/ and out/sample_capture/ (journal: out/journal.jsonl; summary: $(SWATCH) status out)"

# The whole test suite (tests that need ../shared skip with a message when it is absent),
# the fuzz targets (tests/fuzz.rs) for 8 s each among them.
test: setup
	$(CARGO) test --release

# The fuzz targets alone, longer (make test runs them 8 s each): FUZZ_SECONDS per target.
FUZZ_SECONDS ?= 120
fuzz: setup
	SWATCH_FUZZ_SECONDS=$(FUZZ_SECONDS) $(CARGO) test --release --test tests fuzz:: -- --nocapture

# Speed against error for each speed setting and both methods: on the 46 independent dev
# captures per half of the tuned/held-out split (table + target/devset_speed_error.png), and
# on swatch's own Table 3 renders beside the paper's Table 3; where the time of `swatch estimate`
# goes, per stage, on a 716x716 capture and a 400x400 dev capture.
bench: setup
	$(CARGO) bench --bench devset
	$(CARGO) bench --bench estimate
	$(CARGO) bench --bench estimate_stages
	$(CARGO) bench --bench hdr
	$(CARGO) bench --bench merge_files
	$(CARGO) bench --bench process
	$(CARGO) bench --bench mesostructure
	$(CARGO) bench --bench watch

clean:
	$(CARGO) clean
	rm -rf out
