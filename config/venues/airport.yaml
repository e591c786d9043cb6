# Airport: long concourses, travellers with luggage walk briskly; wide, busy halls.
venue:
  name: airport
escort:
  cruise_speed_mps: 1.1
  lag_gap_m: 4.0
  halt_gap_m: 5.0              # must exceed lag_gap_m
  prompt:
    text: "Please follow me to your gate."
    interval_s: 5.0
