<?xml version="1.0" encoding="UTF-8"?>
<!-- OPI: a one-way urban road W0 -> M -> E0 (x from 0 to 400 m). Lane 0 sidewalk (2 m), lane 1 parking strip (2.5 m,
     custom1 only), lanes 2-3 driving lanes (3.2 m). At M (x = 200) footpaths S (south) and N (north) meet the road and
     an unmarked crossing (priority="false") spans the western arm: pedestrians cross there from behind the cars
     parked on the strip. -->
<nodes>
    <node id="W0" x="0.0" y="0.0" type="priority"/>
    <node id="M" x="200.0" y="0.0" type="priority"/>
    <node id="E0" x="400.0" y="0.0" type="priority"/>
    <node id="S" x="200.0" y="-30.0" type="priority"/>
    <node id="N" x="200.0" y="30.0" type="priority"/>
</nodes>
