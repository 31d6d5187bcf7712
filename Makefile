# swatch: the two commands a new user needs are `make demo` and `make test`.
# Each installs the system packages first when they are missing (scripts/setup.sh).

CARGO ?= cargo

.PHONY: setup build demo test bench clean

setup:
	@bash scripts/setup.sh

build: setup
	$(CARGO) build --release

# Processes the bundled bracketed capture (JPEG brackets with EXIF, a colour chart) into a
# material package and says where it is.
demo: build
	./target/release/swatch process tests/data/bracketed_capture --out out
	@echo "material package written to out/bracketed_capture/ (material.json, preview.png, sphere.exr, exemplar_hdr.exr, probe_hdr.exr)"

# The whole test suite (tests that need ../shared skip with a message when it is absent).
test: setup
	$(CARGO) test --release

# Speed against error for each speed setting and both methods, beside the paper's Table 3.
bench: setup
	$(CARGO) bench --bench estimate
	$(CARGO) bench --bench hdr
	$(CARGO) bench --bench process

clean:
	$(CARGO) clean
	rm -rf out
