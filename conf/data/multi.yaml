# Several categories, one model: the embedded chairs, airplanes and tables (num_shapes of each), one
# category label per family. data.families lists procedural families; data.roots adds folders of meshes,
# each one category named after its folder (a ShapeNet synset folder: data.roots=[/data/ShapeNetCore.v2/03001627,
# /data/ShapeNetCore.v2/04379243]). One basis for all categories, its fit rows shared among them by
# data.select_quota (proportional: each category's share); validation and test drawn per category.
# train.py makes the model class-conditional (conditioning.enabled=null: auto for data=multi).
name: multi
source: multi
families: [chairs, airplanes, tables]
roots: []
num_shapes: 3000   # of each family
select: random
select_n: null     # min(1000, every training candidate), shared among the categories by select_quota
select_quota: proportional
