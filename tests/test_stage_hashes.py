"""Every stage directory name (a hash of the stage's config) of the presets, tasks and appendix
variants, and the ``--plan`` text of a few runs and studies, recorded before the orchestration
layer was rewritten (the paper preset before its fast path is ``paper-sb3``): a
change that renames a stage orphans every cache built before it.
Computed from configs alone; nothing trains."""

import pytest

from misreward import cli, pipeline


CASES = {}
for p in ("quick", "demo", "paper-sb3", "paper-exact", "paper"):
    CASES[f"{p}"] = pipeline.preset(p)
for t in ("feeding", "itch_scratching", "lunar_lander", "half_cheetah"):
    CASES[f"quick/{t}"] = pipeline.preset("quick", task=t)
CASES["paper-sb3/feeding"] = pipeline.preset("paper-sb3", task="feeding")
CASES["quick/datagen"] = pipeline.preset("quick", data_source="checkpoints")
CASES["quick/klpenalty"] = pipeline.preset("quick", kl_penalty=0.1, feature_sets=("full",))
CASES["quick/iterative"] = pipeline.preset("quick", iterations=2)
CASES["paper-sb3/iterative"] = pipeline.preset("paper-sb3", iterations=5, seeds=(0,), feature_sets=("full",))

PINNED = {'quick': {'expert': 'policies/e0edb7afd68c',
           'expert_eval': 'evaluations/d8df992eb0f4',
           'dataset/s0': 'datasets/f93544e06a8c',
           'gt/s0': 'policies/e0edb7afd68c',
           'gt_eval/s0': 'evaluations/d8df992eb0f4',
           'gt_eval_stoch/s0': 'evaluations/cd3b6c997379',
           'reward/s0/full': 'rewards/036097ddaf5f',
           'pref/s0/full': 'policies/c9544b356160',
           'pref_eval/s0/full': 'evaluations/93295237ec4e',
           'pref_eval_stoch/s0/full': 'evaluations/c9c98df872f0',
           'reward/s0/causal': 'rewards/c7854be14714',
           'pref/s0/causal': 'policies/ac0c706cbdda',
           'pref_eval/s0/causal': 'evaluations/d1c74cc066aa',
           'pref_eval_stoch/s0/causal': 'evaluations/5e4788c9f311'},
 'demo': {'expert': 'policies/e0edb7afd68c',
          'expert_eval': 'evaluations/d8df992eb0f4',
          'dataset/s0': 'datasets/f93544e06a8c',
          'gt/s0': 'policies/e0edb7afd68c',
          'gt_eval/s0': 'evaluations/d8df992eb0f4',
          'gt_eval_stoch/s0': 'evaluations/cd3b6c997379',
          'reward/s0/full': 'rewards/1a18af957916',
          'pref/s0/full': 'policies/d033cd1e6d71',
          'pref_eval/s0/full': 'evaluations/502f4f173a2d',
          'pref_eval_stoch/s0/full': 'evaluations/7e72a54b45a9',
          'reward/s0/causal': 'rewards/594440af0ace',
          'pref/s0/causal': 'policies/3d182723ac02',
          'pref_eval/s0/causal': 'evaluations/04915db652db',
          'pref_eval_stoch/s0/causal': 'evaluations/cdb1654a93ad'},
 'paper-sb3': {'expert': 'policies/6d8cddd365dd',
           'expert_eval': 'evaluations/ba7639d79d34',
           'dataset/s0': 'datasets/3e4ad659bb91',
           'gt/s0': 'policies/6d8cddd365dd',
           'gt_eval/s0': 'evaluations/ba7639d79d34',
           'gt_eval_stoch/s0': 'evaluations/515095a11569',
           'reward/s0/full': 'rewards/154d80d626b2',
           'pref/s0/full': 'policies/e9bfe060c610',
           'pref_eval/s0/full': 'evaluations/e763c0cb4b41',
           'pref_eval_stoch/s0/full': 'evaluations/191a49b7d8a0',
           'reward/s0/causal': 'rewards/272909d895ff',
           'pref/s0/causal': 'policies/d8e10fca01cf',
           'pref_eval/s0/causal': 'evaluations/338db4599196',
           'pref_eval_stoch/s0/causal': 'evaluations/cc725986834d',
           'dataset/s1': 'datasets/08befa8bc974',
           'gt/s1': 'policies/64f8f484ae9f',
           'gt_eval/s1': 'evaluations/c36d0aac207b',
           'gt_eval_stoch/s1': 'evaluations/d110f664f798',
           'reward/s1/full': 'rewards/97d2c2c480da',
           'pref/s1/full': 'policies/323a614df502',
           'pref_eval/s1/full': 'evaluations/84d7d567b690',
           'pref_eval_stoch/s1/full': 'evaluations/4b541925e223',
           'reward/s1/causal': 'rewards/9e1bec197116',
           'pref/s1/causal': 'policies/f9b82e707a1c',
           'pref_eval/s1/causal': 'evaluations/7bb7cc8d9932',
           'pref_eval_stoch/s1/causal': 'evaluations/1f21bf91eb5f',
           'dataset/s2': 'datasets/6134944eeecf',
           'gt/s2': 'policies/4f012834715a',
           'gt_eval/s2': 'evaluations/dee70615ace1',
           'gt_eval_stoch/s2': 'evaluations/71b7ed1ab175',
           'reward/s2/full': 'rewards/62377eeb7761',
           'pref/s2/full': 'policies/09465d5ac6c5',
           'pref_eval/s2/full': 'evaluations/02fa0527e96b',
           'pref_eval_stoch/s2/full': 'evaluations/ca04dcc50739',
           'reward/s2/causal': 'rewards/1e2fe73442c7',
           'pref/s2/causal': 'policies/53a7a845312a',
           'pref_eval/s2/causal': 'evaluations/e1aea56ce298',
           'pref_eval_stoch/s2/causal': 'evaluations/8ac3c2cc28a9'},
 'paper-exact': {'expert': 'policies/6d8cddd365dd',
                 'expert_eval': 'evaluations/ba7639d79d34',
                 'dataset/s0': 'datasets/3e4ad659bb91',
                 'gt/s0': 'policies/5e58425371bb',
                 'gt_eval/s0': 'evaluations/a9e6334d9449',
                 'gt_eval_stoch/s0': 'evaluations/21d33d55ff38',
                 'reward/s0/full': 'rewards/94b9a85fc677',
                 'pref/s0/full': 'policies/cba7b5e04e95',
                 'pref_eval/s0/full': 'evaluations/b0e44dfe8e87',
                 'pref_eval_stoch/s0/full': 'evaluations/fe4d05c847d3',
                 'reward/s0/causal': 'rewards/91fefaff077b',
                 'pref/s0/causal': 'policies/2f0519ebb2c4',
                 'pref_eval/s0/causal': 'evaluations/7703556c9c16',
                 'pref_eval_stoch/s0/causal': 'evaluations/84483e3a11f7',
                 'dataset/s1': 'datasets/08befa8bc974',
                 'gt/s1': 'policies/3057209f8323',
                 'gt_eval/s1': 'evaluations/e415ed418fc3',
                 'gt_eval_stoch/s1': 'evaluations/aa1c2c504996',
                 'reward/s1/full': 'rewards/9b0e40305cd5',
                 'pref/s1/full': 'policies/201895377072',
                 'pref_eval/s1/full': 'evaluations/c5e9cf107e6d',
                 'pref_eval_stoch/s1/full': 'evaluations/5a9c09122ee2',
                 'reward/s1/causal': 'rewards/35b535daf723',
                 'pref/s1/causal': 'policies/901b6919e13b',
                 'pref_eval/s1/causal': 'evaluations/c81b9aee0bd7',
                 'pref_eval_stoch/s1/causal': 'evaluations/cdf98bb144d7',
                 'dataset/s2': 'datasets/6134944eeecf',
                 'gt/s2': 'policies/d3d56283ac49',
                 'gt_eval/s2': 'evaluations/fa347f275db7',
                 'gt_eval_stoch/s2': 'evaluations/4878b45640a4',
                 'reward/s2/full': 'rewards/a8f0504eae40',
                 'pref/s2/full': 'policies/b69feed3d8eb',
                 'pref_eval/s2/full': 'evaluations/8a8f84193782',
                 'pref_eval_stoch/s2/full': 'evaluations/4888b2dd48fc',
                 'reward/s2/causal': 'rewards/244bc243e4c9',
                 'pref/s2/causal': 'policies/4e367478861e',
                 'pref_eval/s2/causal': 'evaluations/3b24251f95c8',
                 'pref_eval_stoch/s2/causal': 'evaluations/09df4d32d2fa'},
 'quick/feeding': {'expert': 'policies/203d358c146e',
                   'expert_eval': 'evaluations/1bfe3dc24555',
                   'dataset/s0': 'datasets/d9a1f3f6d65c',
                   'gt/s0': 'policies/203d358c146e',
                   'gt_eval/s0': 'evaluations/1bfe3dc24555',
                   'gt_eval_stoch/s0': 'evaluations/42739466ff31',
                   'reward/s0/full': 'rewards/e02fedf9b4a7',
                   'pref/s0/full': 'policies/9f7ae451186b',
                   'pref_eval/s0/full': 'evaluations/eb55fd8c82f6',
                   'pref_eval_stoch/s0/full': 'evaluations/246b7eabeec6',
                   'reward/s0/causal': 'rewards/753ec389186c',
                   'pref/s0/causal': 'policies/c76fc86c6882',
                   'pref_eval/s0/causal': 'evaluations/6f0f8112b2c8',
                   'pref_eval_stoch/s0/causal': 'evaluations/cccb7d400c18'},
 'quick/itch_scratching': {'expert': 'policies/98a92ed6eb1b',
                           'expert_eval': 'evaluations/acb92bf4c463',
                           'dataset/s0': 'datasets/7dddcaaac9f8',
                           'gt/s0': 'policies/98a92ed6eb1b',
                           'gt_eval/s0': 'evaluations/acb92bf4c463',
                           'gt_eval_stoch/s0': 'evaluations/0f2c1314fe31',
                           'reward/s0/full': 'rewards/bd6881b3b814',
                           'pref/s0/full': 'policies/a9fc6e72c94a',
                           'pref_eval/s0/full': 'evaluations/1710a65b5e54',
                           'pref_eval_stoch/s0/full': 'evaluations/1fd7a63bf6fd',
                           'reward/s0/causal': 'rewards/85dd65762f4b',
                           'pref/s0/causal': 'policies/dc1803eaa3a6',
                           'pref_eval/s0/causal': 'evaluations/a40685c4b9e0',
                           'pref_eval_stoch/s0/causal': 'evaluations/d8fc85e6e744'},
 'quick/lunar_lander': {'expert': 'policies/71ecb78bb4ca',
                        'expert_eval': 'evaluations/468574c03552',
                        'dataset/s0': 'datasets/f8f98a1edd21',
                        'gt/s0': 'policies/71ecb78bb4ca',
                        'gt_eval/s0': 'evaluations/468574c03552',
                        'gt_eval_stoch/s0': 'evaluations/25e7cc6f4ac4',
                        'reward/s0/full': 'rewards/8a5271f47e67',
                        'pref/s0/full': 'policies/d99a4c1da37c',
                        'pref_eval/s0/full': 'evaluations/a12d2293b5b8',
                        'pref_eval_stoch/s0/full': 'evaluations/3e66af36bff8',
                        'reward/s0/causal': 'rewards/469f28c73d63',
                        'pref/s0/causal': 'policies/bd4d850bd7a2',
                        'pref_eval/s0/causal': 'evaluations/554410cf889d',
                        'pref_eval_stoch/s0/causal': 'evaluations/acd123f2a489'},
 'quick/half_cheetah': {'expert': 'policies/22abdf5a2853',
                        'expert_eval': 'evaluations/e922d5cba18c',
                        'dataset/s0': 'datasets/d31ca652d6ad',
                        'gt/s0': 'policies/22abdf5a2853',
                        'gt_eval/s0': 'evaluations/e922d5cba18c',
                        'gt_eval_stoch/s0': 'evaluations/159451c7b8d3',
                        'reward/s0/full': 'rewards/8b7785cce903',
                        'pref/s0/full': 'policies/2c30fc56b8d1',
                        'pref_eval/s0/full': 'evaluations/62e627b7237d',
                        'pref_eval_stoch/s0/full': 'evaluations/ba5f5c415a56',
                        'reward/s0/causal': 'rewards/9e7e67a0a049',
                        'pref/s0/causal': 'policies/6b825291b8b9',
                        'pref_eval/s0/causal': 'evaluations/9254cc3ba80b',
                        'pref_eval_stoch/s0/causal': 'evaluations/980c0e34dc94'},
 'paper-sb3/feeding': {'expert': 'policies/203d358c146e',
                   'expert_eval': 'evaluations/3ea19b0dfe06',
                   'dataset/s0': 'datasets/3192b16ad7f6',
                   'gt/s0': 'policies/203d358c146e',
                   'gt_eval/s0': 'evaluations/3ea19b0dfe06',
                   'gt_eval_stoch/s0': 'evaluations/5755f32dd51c',
                   'reward/s0/full': 'rewards/bf58c85642c9',
                   'pref/s0/full': 'policies/c40f75ff74ee',
                   'pref_eval/s0/full': 'evaluations/82de4a27683c',
                   'pref_eval_stoch/s0/full': 'evaluations/01bccad616fe',
                   'reward/s0/causal': 'rewards/778eb8e7e105',
                   'pref/s0/causal': 'policies/827b5b049a9b',
                   'pref_eval/s0/causal': 'evaluations/d7b9e9cb6c09',
                   'pref_eval_stoch/s0/causal': 'evaluations/d72c42057864',
                   'dataset/s1': 'datasets/60e8cd5e0360',
                   'gt/s1': 'policies/ec69c5a17be2',
                   'gt_eval/s1': 'evaluations/734bde681ea8',
                   'gt_eval_stoch/s1': 'evaluations/6b952f37bbca',
                   'reward/s1/full': 'rewards/ccbbe22f7db0',
                   'pref/s1/full': 'policies/5ba478fbea4f',
                   'pref_eval/s1/full': 'evaluations/e43feb9a4a79',
                   'pref_eval_stoch/s1/full': 'evaluations/c79c92f2d1be',
                   'reward/s1/causal': 'rewards/f331656fdad7',
                   'pref/s1/causal': 'policies/6967ae52307f',
                   'pref_eval/s1/causal': 'evaluations/da5120211853',
                   'pref_eval_stoch/s1/causal': 'evaluations/81b5fb5f6cf7',
                   'dataset/s2': 'datasets/d010ae8334a8',
                   'gt/s2': 'policies/dfc1af306722',
                   'gt_eval/s2': 'evaluations/b761beb72b0c',
                   'gt_eval_stoch/s2': 'evaluations/39affff0720d',
                   'reward/s2/full': 'rewards/f75073648cbc',
                   'pref/s2/full': 'policies/90f249d783f5',
                   'pref_eval/s2/full': 'evaluations/145c20027bfb',
                   'pref_eval_stoch/s2/full': 'evaluations/fb8a76d6741c',
                   'reward/s2/causal': 'rewards/c884f0eee34e',
                   'pref/s2/causal': 'policies/35318d48c851',
                   'pref_eval/s2/causal': 'evaluations/85067a7bfb3e',
                   'pref_eval_stoch/s2/causal': 'evaluations/1a60f25120fc'},
 'quick/datagen': {'expert': 'policies/e0edb7afd68c',
                   'expert_eval': 'evaluations/d8df992eb0f4',
                   'checkpoints': 'policies/6d8fb4c2bba7',
                   'dataset/s0': 'datasets/31f504d1b7ab',
                   'gt/s0': 'policies/e0edb7afd68c',
                   'gt_eval/s0': 'evaluations/d8df992eb0f4',
                   'gt_eval_stoch/s0': 'evaluations/cd3b6c997379',
                   'reward/s0/full': 'rewards/c2d83d6928a4',
                   'pref/s0/full': 'policies/bc0685681029',
                   'pref_eval/s0/full': 'evaluations/8038e3b92ca2',
                   'pref_eval_stoch/s0/full': 'evaluations/74fcc896ac5e',
                   'reward/s0/causal': 'rewards/f3cc99a91eb2',
                   'pref/s0/causal': 'policies/e6edf401ea11',
                   'pref_eval/s0/causal': 'evaluations/b0a455951c85',
                   'pref_eval_stoch/s0/causal': 'evaluations/526bdd8ac4e6'},
 'quick/klpenalty': {'expert': 'policies/e0edb7afd68c',
                     'expert_eval': 'evaluations/d8df992eb0f4',
                     'dataset/s0': 'datasets/f93544e06a8c',
                     'gt/s0': 'policies/e0edb7afd68c',
                     'gt_eval/s0': 'evaluations/d8df992eb0f4',
                     'gt_eval_stoch/s0': 'evaluations/cd3b6c997379',
                     'reward/s0/full': 'rewards/036097ddaf5f',
                     'pref/s0/full': 'policies/c9544b356160',
                     'pref_eval/s0/full': 'evaluations/93295237ec4e',
                     'discriminator/s0/full': 'discriminators/d85b364db395',
                     'pref_kl/s0/full': 'policies/0ee680cfe23e',
                     'pref_kl_eval/s0/full': 'evaluations/a3c83e21f664',
                     'pref_eval_stoch/s0/full': 'evaluations/24d18a59e0f0'},
 'quick/iterative': {'expert': 'policies/e0edb7afd68c',
                     'expert_eval': 'evaluations/d8df992eb0f4',
                     'dataset/s0': 'datasets/f93544e06a8c',
                     'gt/s0': 'policies/e0edb7afd68c',
                     'gt_eval/s0': 'evaluations/d8df992eb0f4',
                     'gt_eval_stoch/s0': 'evaluations/cd3b6c997379',
                     'reward/s0/full': 'rewards/036097ddaf5f',
                     'pref/s0/full': 'policies/c9544b356160',
                     'pref_eval/s0/full': 'evaluations/93295237ec4e',
                     'round1/s0/full': 'rounds/e99bb55ac20c',
                     'round1_eval/s0/full': 'evaluations/ac58e2dfb51a',
                     'round2/s0/full': 'rounds/55fea3ec94b4',
                     'round2_eval/s0/full': 'evaluations/0ac1e25f07aa',
                     'pref_eval_stoch/s0/full': 'evaluations/083b72a99125',
                     'reward/s0/causal': 'rewards/c7854be14714',
                     'pref/s0/causal': 'policies/ac0c706cbdda',
                     'pref_eval/s0/causal': 'evaluations/d1c74cc066aa',
                     'round1/s0/causal': 'rounds/1de1a46ab569',
                     'round1_eval/s0/causal': 'evaluations/ff5cfed10072',
                     'round2/s0/causal': 'rounds/7da0acafedbf',
                     'round2_eval/s0/causal': 'evaluations/d777b88fc5eb',
                     'pref_eval_stoch/s0/causal': 'evaluations/d15b7ad292ca'},
 'paper-sb3/iterative': {'expert': 'policies/6d8cddd365dd',
                     'expert_eval': 'evaluations/ba7639d79d34',
                     'dataset/s0': 'datasets/3e4ad659bb91',
                     'gt/s0': 'policies/6d8cddd365dd',
                     'gt_eval/s0': 'evaluations/ba7639d79d34',
                     'gt_eval_stoch/s0': 'evaluations/515095a11569',
                     'reward/s0/full': 'rewards/154d80d626b2',
                     'pref/s0/full': 'policies/e9bfe060c610',
                     'pref_eval/s0/full': 'evaluations/e763c0cb4b41',
                     'round1/s0/full': 'rounds/e8922974425f',
                     'round1_eval/s0/full': 'evaluations/b13a72bb5881',
                     'round2/s0/full': 'rounds/987561d8a8c6',
                     'round2_eval/s0/full': 'evaluations/ca1fa24ac7c8',
                     'round3/s0/full': 'rounds/82a777134dc6',
                     'round3_eval/s0/full': 'evaluations/93c2267aa7eb',
                     'round4/s0/full': 'rounds/7316da88588d',
                     'round4_eval/s0/full': 'evaluations/6985c7bab85e',
                     'round5/s0/full': 'rounds/7e3e642c6274',
                     'round5_eval/s0/full': 'evaluations/b4645fc6d9cb',
                     'pref_eval_stoch/s0/full': 'evaluations/e5f748297022'},
 'paper': {'expert': 'policies/5399736e1df6',
           'expert_eval': 'evaluations/5442a5572c81',
           'dataset/s0': 'datasets/e92f6ada5aba',
           'gt/s0': 'policies/5399736e1df6',
           'gt_eval/s0': 'evaluations/5442a5572c81',
           'gt_eval_stoch/s0': 'evaluations/0c6b725a3110',
           'reward/s0/full': 'rewards/4769f48d94b4',
           'pref/s0/full': 'policies/f92468046311',
           'pref_eval/s0/full': 'evaluations/30fe8e200bef',
           'pref_eval_stoch/s0/full': 'evaluations/f4e8d5a7ac72',
           'reward/s0/causal': 'rewards/30f5dbf70c8e',
           'pref/s0/causal': 'policies/4053399f7e34',
           'pref_eval/s0/causal': 'evaluations/2d8260b120bc',
           'pref_eval_stoch/s0/causal': 'evaluations/389b0eb3100d',
           'dataset/s1': 'datasets/18213cc6c21a',
           'gt/s1': 'policies/4df76e0a1e69',
           'gt_eval/s1': 'evaluations/d1314c2813dd',
           'gt_eval_stoch/s1': 'evaluations/660b6fd3491a',
           'reward/s1/full': 'rewards/c54666eabe1f',
           'pref/s1/full': 'policies/98311577dec9',
           'pref_eval/s1/full': 'evaluations/770f7164eb49',
           'pref_eval_stoch/s1/full': 'evaluations/066ed0c21ca8',
           'reward/s1/causal': 'rewards/30f235cc5cac',
           'pref/s1/causal': 'policies/e08d0d535910',
           'pref_eval/s1/causal': 'evaluations/ed9f05201e6c',
           'pref_eval_stoch/s1/causal': 'evaluations/f5553c6e2862',
           'dataset/s2': 'datasets/7d7a7cbbf40e',
           'gt/s2': 'policies/09f7bde31d00',
           'gt_eval/s2': 'evaluations/92bfd7adf876',
           'gt_eval_stoch/s2': 'evaluations/19abaf1431d6',
           'reward/s2/full': 'rewards/39cfc6553ee2',
           'pref/s2/full': 'policies/978721e963b3',
           'pref_eval/s2/full': 'evaluations/808eede3c45a',
           'pref_eval_stoch/s2/full': 'evaluations/d9b78fbcbfd1',
           'reward/s2/causal': 'rewards/837c3d2b73e4',
           'pref/s2/causal': 'policies/4b990a366469',
           'pref_eval/s2/causal': 'evaluations/00590513da09',
           'pref_eval_stoch/s2/causal': 'evaluations/8db5a5500eed'}}

PLANS = {'run --preset quick --plan': 'run quick: reacher, features full,causal, seeds 0\n'
                              '3 RL policies: 0 trained, 3 to train; 2 reward models: 0 trained\n'
                              '  to train: 1 expert, 2 PREF\n'
                              '  reacher sac: 240,000 env steps left, no finished sac reacher policy here to time it\n',
 'run --preset paper-sb3 --plan': 'run paper-sb3: reacher, features full,causal, seeds 0,1,2\n'
                              '9 RL policies: 0 trained, 9 to train; 6 reward models: 0 trained\n'
                              '  to train: 1 expert, 6 PREF, 2 GT\n'
                              '  reacher sac: 9,000,000 env steps left, no finished sac reacher policy here to time '
                              'it\n',
 'run --preset paper --plan': 'run paper: reacher, features full,causal, seeds 0,1,2\n'
                              '9 RL policies: 0 trained, 9 to train; 6 reward models: 0 trained\n'
                              '  to train: 1 expert, 6 PREF, 2 GT\n'
                              '  reacher sac (population): 9,000,000 env steps left, no finished population sac reacher '
                              'policy here to time it\n',
 'run --preset paper-exact --task feeding --plan': 'run paper-exact: feeding, features full,causal, seeds 0,1,2\n'
                                                   '9 RL policies: 0 trained, 9 to train; 6 reward models: 0 trained\n'
                                                   '  to train: 1 expert, 6 PREF, 2 GT\n'
                                                   '  feeding ppo: 9,000,000 env steps left, no finished ppo feeding '
                                                   'policy here to time it\n',
 'run --preset quick --data-source checkpoints --kl-penalty 0.1 --plan': 'run quick: reacher, features full,causal, '
                                                                         'seeds 0\n'
                                                                         '6 RL policies: 0 trained, 6 to train; 2 '
                                                                         'reward models: 0 trained\n'
                                                                         '  to train: 2 expert, 2 PREF, 2 PREF λ\n'
                                                                         '  reacher sac: 480,000 env steps left, no '
                                                                         'finished sac reacher policy here to time '
                                                                         'it\n',
 'study noise --preset demo --seeds 1 --plan': 'study noise: 10 cells, 0 finished before, 10 to run\n'
                                               '11 RL policies: 0 trained, 11 to train; 10 reward models: 0 trained\n'
                                               '  to train: 1 expert, 10 PREF\n'
                                               '  reacher sac: 880,000 env steps left, no finished sac reacher policy '
                                               'here to time it\n',
 'study datagen --preset quick --seeds 1 --plan': 'study datagen: 4 cells, 0 finished before, 4 to run\n'
                                                  '6 RL policies: 0 trained, 6 to train; 4 reward models: 0 trained\n'
                                                  '  to train: 2 expert, 4 PREF\n'
                                                  '  reacher sac: 480,000 env steps left, no finished sac reacher '
                                                  'policy here to time it\n',
 'study klpenalty --preset quick --seeds 1 --plan': 'study klpenalty: 5 cells, 0 finished before, 5 to run\n'
                                                    '6 RL policies: 0 trained, 6 to train; 1 reward models: 0 trained\n'
                                                    '  to train: 1 expert, 1 PREF, 4 PREF λ\n'
                                                    '  reacher sac: 480,000 env steps left, no finished sac reacher '
                                                    'policy here to time it\n',
 'study iterative --preset paper-sb3 --seeds 1 --plan': 'study iterative: 4 cells, 0 finished before, 4 to run\n'
                                                    '13 RL policies: 0 trained, 13 to train; 2 reward models: 0 '
                                                    'trained\n'
                                                    '  to train: 1 expert, 2 PREF, 10 round\n'
                                                    '  reacher sac: 3,400,000 env steps left, no finished sac reacher '
                                                    'policy here to time it\n',
 'study table1 --preset paper-sb3 --plan': 'study table1: 27 cells, 0 finished before, 27 to run\n'
                                       '36 RL policies: 0 trained, 36 to train; 27 reward models: 0 trained\n'
                                       '  to train: 3 expert, 27 PREF, 6 GT\n'
                                       '  feeding ppo: 12,000,000 env steps left, no finished ppo feeding policy here '
                                       'to time it\n'
                                       '  itch_scratching ppo: 48,000,000 env steps left, no finished ppo '
                                       'itch_scratching policy here to time it\n'
                                       '  reacher sac: 12,000,000 env steps left, no finished sac reacher policy here '
                                       'to time it\n'}


@pytest.mark.parametrize("case", list(PINNED))
def test_stage_names_are_the_recorded_ones(case):
    """The graph holds exactly the recorded stages, and each row reads the recorded ones. The
    labels are those of the walk over the stage configs that recorded them (before the graph)."""
    cfg, pinned = CASES[case], PINNED[case]
    g = pipeline.graph(cfg)
    assert sorted(g.nodes) == sorted(set(pinned.values()))
    assert (g.expert, g.expert_eval) == (pinned["expert"], pinned["expert_eval"])
    for b in g.branches:
        s, x = f"s{b.seed}", f"s{b.seed}/{b.feature_set}"
        assert [b.dataset, b.gt, b.gt_eval, b.gt_eval_stoch] == [pinned[f"{k}/{s}"] for k in ("dataset", "gt", "gt_eval", "gt_eval_stoch")]
        last = f"round{cfg.iterations}" if cfg.iterations else "pref_kl" if cfg.kl_penalty else "pref"
        assert [b.pref, b.pref_eval, b.pref_eval_stoch] == [pinned[f"{last}/{x}"], pinned[f"{last}_eval/{x}"], pinned[f"pref_eval_stoch/{x}"]]
        assert b.reward == pinned[f"{last}/{x}" if cfg.iterations else f"reward/{x}"]
        assert b.discriminator == pinned.get(f"discriminator/{x}")
        assert [r for r, _, _ in b.rounds] == ([pinned[f"reward/{x}"]] + [pinned[f"round{k}/{x}"] for k in range(1, cfg.iterations + 1)]
                                              if cfg.iterations else [])


@pytest.mark.parametrize("args", list(PLANS))
def test_plan_text_is_the_recorded_one(args, tmp_path, capsys):
    assert cli.main([*args.split(), "--out", str(tmp_path)]) == 0
    assert capsys.readouterr().out == PLANS[args]
