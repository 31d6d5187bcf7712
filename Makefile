# swatch: the two commands a new user needs are `make demo` and `make test`.
# Each installs the system packages first when they are missing (scripts/setup.sh).

CARGO ?= cargo

.PHONY: setup build demo test bench clean

setup:
	@bash scripts/setup.sh

build: setup
	$(CARGO) build --release

# Estimates the material of the bundled sample capture and says where the package is.
demo: build
	./target/release/swatch estimate tests/data/sample_capture --out out/sample_capture
	@echo "material package written to out/sample_capture/ (material.json, sphere.exr, preview.png)"

# The whole test suite (tests that need ../shared skip with a message when it is absent).
test: setup
	$(CARGO) test --release

# Speed against error for each speed setting and both methods, beside the paper's Table 3.
bench: setup
	$(CARGO) bench --bench estimate

clean:
	$(CARGO) clean
	rm -rf out
