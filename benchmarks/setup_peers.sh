#!/usr/bin/env bash
# A virtual environment with the peers that cannot share stlc's interpreter: PyTeLo needs
# antlr4-python3-runtime 4.13, rtamt (a dev dependency of stlc) pins 4.7. stlcg++ lives there too,
# and stlrom (built from its sdist: it needs bison and flex, e.g. apt-get install bison flex), and
# PSY-TaLiRo (benchmarks/falsify.py: its uniform random and dual annealing beside stlc's falsifiers).
set -euo pipefail
here="$(cd "$(dirname "$0")" && pwd)"
python3 -m venv --system-site-packages "$here/.peers"
"$here/.peers/bin/python" -m pip install -q 'pytelo==1.0.3' 'stlcgpp==0.0.2' 'antlr4-python3-runtime==4.13.2'
"$here/.peers/bin/python" -m pip install -q 'psy-taliro==3.2.0'
"$here/.peers/bin/python" -m pip install -q 'stlrom==0.4.0' || echo "stlrom did not build (bison and flex needed)"
echo "peers installed in $here/.peers"
