"""Controller synthesis for STL specs (the seed paper): dynamics, reference control, CBF filter."""
