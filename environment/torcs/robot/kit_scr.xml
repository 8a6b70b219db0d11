<?xml version="1.0" encoding="UTF-8"?>
<!-- The kit's SCR server robot (environment/torcs/robot/kit_scr.cpp).
     "port" is the UDP port when KIT_SCR_PORT is not set. -->
<!DOCTYPE params SYSTEM "../../config/params.dtd">
<params name="kit_scr" type="robotdef">
  <section name="Robots">
    <section name="index">
      <section name="0">
        <attstr name="name" val="kit_scr"></attstr>
        <attstr name="desc" val="SCR server over UDP (the kit's)"></attstr>
        <attstr name="team" val="thesis kit"></attstr>
        <attstr name="author" val="thesis kit"></attstr>
        <attstr name="car name" val="car1-trb1"></attstr>
        <attnum name="race number" val="1"></attnum>
        <attnum name="red" val="0.9"></attnum>
        <attnum name="green" val="0.2"></attnum>
        <attnum name="blue" val="0.1"></attnum>
        <attnum name="port" val="3001"></attnum>
      </section>
    </section>
  </section>
</params>
