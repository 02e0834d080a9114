<?xml version="1.0" encoding="UTF-8"?>
<edges>
    <edge id="AB" from="A" to="B" priority="2" numLanes="3" speed="13.89">
        <lane index="0" allow="custom1" width="2.5"/>
        <lane index="1" allow="passenger" width="3.2"/>
        <lane index="2" allow="passenger" width="3.2"/>
    </edge>
</edges>
