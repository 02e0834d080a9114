<?xml version="1.0" encoding="UTF-8"?>
<edges>
    <edge id="AB" from="A" to="B" priority="2" numLanes="3" speed="16.67" width="3.2"/>
</edges>
