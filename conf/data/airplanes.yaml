# Embedded: procedural airplanes (fuselage, swept wings, tail types, 0/2/4 engines).
# As data=chairs: 10 000 shapes, 1000 validation and 1000 test references, the basis fitted on 1000
# random ones of the other 8000, every one of them trained on (train_rows=all); experiment=paper_data
# for 1000 shapes.
name: airplanes
source: procedural
family: airplanes
num_shapes: 10000
select: random
select_n: null   # min(1000, every training candidate): follows data.num_shapes (DataConfig)
