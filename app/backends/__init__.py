"""Ways to score a query photo against every reference of a map, behind one protocol."""
