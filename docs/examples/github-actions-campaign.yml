# The fault campaign of msr-hil on GitHub Actions, in shards: each shard runs every N-th
# entry of the catalogue on a runner of its own and writes its table and a JUnit file;
# a last job merges the shards into the campaign's table and publishes the JUnit files,
# so each entry shows as a test case (failed where the response was not the expected
# one, with the row's figures as its output).
#
# Copy to .github/workflows/ in a checkout of msr-hil. The campaign's runs use no
# real-time settings (msr-hil faults without --rt), which a hosted runner does not give.
name: fault campaign

on:
  push:
  pull_request:
  workflow_dispatch:

permissions:
  contents: read
  checks: write          # the test report
  pull-requests: write   # its comment on a pull request

env:
  SHARDS: 3

jobs:
  shard:
    name: campaign shard ${{ matrix.shard }}/3
    runs-on: ubuntu-latest
    strategy:
      fail-fast: false
      matrix:
        shard: [1, 2, 3]
    steps:
      - uses: actions/checkout@v4
      - uses: dtolnay/rust-toolchain@stable
      - uses: Swatinem/rust-cache@v2
      - name: Build
        run: |
          cargo build --release --workspace
          mkdir -p results
      - name: One run
        # The run's own checks (safe stop, dropped messages, gaps, deadline misses).
        if: matrix.shard == 1
        run: >
          target/release/msr-hil run --no-rt --quiet --mode lockstep
          --out results/run --junit results/junit-run.xml
      - name: Campaign shard ${{ matrix.shard }}
        # Exit 1 (an entry whose data are not complete) still leaves the table and the
        # JUnit file: the report below says which entry.
        run: |
          target/release/msr-hil faults --shard ${{ matrix.shard }}/${{ env.SHARDS }} \
            --out results/shard-${{ matrix.shard }} \
            --junit results/junit-shard-${{ matrix.shard }}.xml
      - name: Keep the shard's results
        if: always()
        uses: actions/upload-artifact@v4
        with:
          name: campaign-shard-${{ matrix.shard }}
          # The tables and the JUnit files (the run folders, with run.mcap, stay here:
          # add results/ whole to keep them).
          path: |
            results/*.xml
            results/shard-*/campaign.json
            results/shard-*/faults.json
            results/shard-*/faults.md
            results/run/summary.json
            results/run/report.md

  merge:
    name: campaign table and report
    needs: shard
    if: always()
    runs-on: ubuntu-latest
    steps:
      - uses: actions/checkout@v4
      - uses: dtolnay/rust-toolchain@stable
      - uses: Swatinem/rust-cache@v2
      - name: Build
        run: cargo build --release -p msr-hil
      - uses: actions/download-artifact@v4
        with:
          pattern: campaign-shard-*
          path: results
          merge-multiple: true
      - name: Merge the shards
        # Exit 1 names an entry that is in none of the shards (a shard that did not run).
        run: |
          target/release/msr-hil faults --merge results/shard-* --out campaign \
            --junit faults-junit.xml
          cat campaign/faults.md >> "$GITHUB_STEP_SUMMARY"
      - name: Publish the JUnit files
        if: always()
        uses: EnricoMi/publish-unit-test-result-action@v2
        with:
          check_name: msr-hil fault campaign
          files: |
            faults-junit.xml
            results/junit-run.xml
      - name: Keep the campaign table
        if: always()
        uses: actions/upload-artifact@v4
        with:
          name: campaign
          path: |
            campaign/
            faults-junit.xml
