"""The check of ``stlc check specs/cs1.stl examples/cs1_reference.csv`` written for rtamt: the baseline
process of ``benchmarks/startup.py`` (its robustness is printed, and compared there with stlc's)."""
import csv
import sys

import rtamt

rows = list(csv.DictReader(open(sys.argv[1])))
box = lambda a, b, c, d: f"((x - {a})/10 >= 0 and ({b} - x)/10 >= 0 and (y - {c})/10 >= 0 and ({d} - y)/10 >= 0)"  # noqa: E731
spec = rtamt.StlDiscreteTimeSpecification()
spec.declare_var("x", "float")
spec.declare_var("y", "float")
spec.spec = (f"(eventually[1:10] ({box(1, 3, 7, 9)} or {box(7, 9, 1, 3)})) and (eventually[11:20] {box(7, 9, 7, 9)}) "
             f"and (always[0:20] not {box(4, 6, 4, 6)})")
spec.parse()
data = {"time": list(range(len(rows))), **{name: [float(r[name]) for r in rows] for name in ("x", "y")}}
print(spec.evaluate(data)[0][1])
