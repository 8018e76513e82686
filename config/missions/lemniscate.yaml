# A figure eight (lemniscate of Gerono) 6 m long and 2 m wide along the north axis, 3 m up.
name: lemniscate
start: {north_m: 0.0, east_m: 0.0, up_m: 0.0}
geofence: {north_min_m: -4.0, north_max_m: 4.0, east_min_m: -3.0, east_max_m: 3.0, up_max_m: 5.0}
segments:
  - type: takeoff
    up_m: 3.0
  - type: lemniscate
    length_m: 6.0
    width_m: 2.0
    axis_bearing_deg: 0.0
    rate_rad_s: 0.5       # phase rate; peak speed at the crossing 0.5 * hypot(3, 2) = 1.8 m/s
    turns: 2
  - type: land
