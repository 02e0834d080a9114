<?xml version="1.0" encoding="UTF-8"?>
<additional>
    <route id="r_main" edges="WC CE"/>
    <route id="r_west" edges="EC CW"/>
    <route id="r_north" edges="SC CN"/>
    <route id="r_south" edges="NC CS"/>
    <route id="r_s_right" edges="SC CE"/>
    <route id="r_n_left" edges="NC CE"/>
</additional>
