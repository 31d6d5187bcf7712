# swatch: the two commands a new user needs are `make demo` and `make test`.
# Each installs the system packages first when they are missing (scripts/setup.sh).

CARGO ?= cargo
# Where cargo puts its builds: CARGO_TARGET_DIR when set (as cargo itself reads it), else target/.
TARGET_DIR := $(if $(CARGO_TARGET_DIR),$(CARGO_TARGET_DIR),target)
SWATCH := $(TARGET_DIR)/release/swatch

.PHONY: setup build demo test bench clean

setup:
	@bash scripts/setup.sh

build: setup
	$(CARGO) build --release

# Runs the station daemon once over the bundled sample inbox (tests/data: a bracketed capture
# with a colour chart and a merged-HDR one) and says where the packages are.
demo: build
	$(SWATCH) watch --once --inbox tests/data --outbox out
	@echo "material packages written to out/bracketed_capture/ and out/sample_capture/ (journal: out/journal.jsonl; summary: $(SWATCH) status out)"

# The whole test suite (tests that need ../shared skip with a message when it is absent).
test: setup
	$(CARGO) test --release

# Speed against error for each speed setting and both methods: on the 46 independent dev
# captures per half of the tuned/held-out split (table + target/devset_speed_error.png), and
# on swatch's own Table 3 renders beside the paper's Table 3.
bench: setup
	$(CARGO) bench --bench devset
	$(CARGO) bench --bench estimate
	$(CARGO) bench --bench hdr
	$(CARGO) bench --bench merge_files
	$(CARGO) bench --bench process
	$(CARGO) bench --bench mesostructure
	$(CARGO) bench --bench watch

clean:
	$(CARGO) clean
	rm -rf out
