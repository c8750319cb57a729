#!/usr/bin/env bash
# test.sh: the test command (README; CI runs it through .ci/run).
#
#   bash scripts/test.sh
#
# Runs scripts/setup.sh, then the C++ tests (ctest over build/), then pytest over tests/
# when any tests/**/test_*.py exists. Exits non-zero on any failure; the last line is
# "summary: N passed, N failed, N skipped" over both runners.
set -uo pipefail

ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$ROOT"

# Browser tests need Debian's chromium: ask setup.sh for it once such a test exists.
setup_args=()
if grep -rlqs --include='test_*.py' -e playwright tests; then setup_args+=(--with-browser); fi

if ! bash scripts/setup.sh "${setup_args[@]}"; then
  echo "test: setup.sh failed (see above); no tests were run"
  echo "summary: 0 passed, 1 failed"
  exit 1
fi

REPORTS=$(mktemp -d)
trap 'rm -rf "$REPORTS"' EXIT

echo "test: ctest"
# --timeout: a hung test fails alone (the slowest takes about 10 s) instead of holding CI to its limit.
ctest --test-dir build --output-on-failure -j2 --timeout 300 --output-junit "$REPORTS/ctest.xml"
ctest_rc=$?

mapfile -t py_tests < <(find tests -name 'test_*.py' -not -path '*/node_modules/*' 2>/dev/null)
if [[ ${#py_tests[@]} -gt 0 ]]; then
  echo "test: pytest (${#py_tests[@]} files)"
  .venv/bin/python -m pytest tests --junitxml="$REPORTS/pytest.xml"
  pytest_rc=$?   # 5 ("no tests collected") counts as a failure: test files exist
else
  echo "test: no tests/**/test_*.py yet; pytest skipped"
  pytest_rc=-1
fi

# Totals from the JUnit reports; a runner that failed without reporting a failed test
# (crash, collection error, no tests) counts as one failure, so the summary never says
# "0 failed" for a failing run.
.venv/bin/python - "$REPORTS" "$ctest_rc" "$pytest_rc" <<'PY'
import os, sys, xml.etree.ElementTree as ET
reports, rcs = sys.argv[1], {"ctest": int(sys.argv[2]), "pytest": int(sys.argv[3])}
total = {"passed": 0, "failed": 0, "skipped": 0}
for name, rc in rcs.items():
    if rc == -1:
        continue
    n = {"passed": 0, "failed": 0, "skipped": 0}
    path = os.path.join(reports, name + ".xml")
    try:
        root = ET.parse(path).getroot()
        for case in root.iter("testcase"):
            status = case.get("status", "")
            if case.find("failure") is not None or case.find("error") is not None or status == "fail":
                n["failed"] += 1
            elif case.find("skipped") is not None or status in ("notrun", "disabled"):
                n["skipped"] += 1
            else:
                n["passed"] += 1
    except (OSError, ET.ParseError):
        pass
    if rc != 0 and n["failed"] == 0:
        n["failed"] = 1
    print(f"test: {name}: exit {rc}, {n['passed']} passed, {n['failed']} failed, {n['skipped']} skipped")
    for k in total:
        total[k] += n[k]
print(f"summary: {total['passed']} passed, {total['failed']} failed, {total['skipped']} skipped")
PY

if [[ $ctest_rc -ne 0 || ( $pytest_rc -ne 0 && $pytest_rc -ne -1 ) ]]; then exit 1; fi
exit 0
